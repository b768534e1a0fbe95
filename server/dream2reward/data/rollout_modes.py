"""How each Meta-World rollout mode acts: the expert, and the ways of failing we generate.

A mode builds an actor `act(step, obs, success_step) -> action` (4-d: Δxyz, grip effort) from
a `RolloutContext`. `success_step` is the first env step at which the environment's own
success flag was set in *this* rollout (None before), so post-success modes react to what
actually happened, not to a schedule. `expert_success` is the expert's first-success step
on this seed, from a run without rendering: modes that fail "part-way" cut at a fraction of it.

Labels never come from the mode: a noisy or slow rollout that succeeds is a success.

Families (the first four are the original generator's; `mw-train` uses only `expert`):
    expert        the scripted policy of `metaworld.policies`
    noise         expert + N(0, σ²) per action dimension
    stall         expert for 20-60 % of its success time, then the arm holds still
    wrong_task    another task's scripted policy on this scene
    random        uniform random actions
    undo          expert for 40-80 %, then the same motion played backwards (undone progress)
    reverse       the expert's motion negated from the start (moves away from the goal)
    missed_grasp  expert with the gripper forced open (grasps miss; pushes may still work)
    drop          expert until it has held the gripper closed for 4-20 steps, then lets go
    overshoot     expert for 60-90 %, then keeps moving along its last direction at full speed
    slow          expert at 30 % of its speed
    wrong_target  expert that perceives the object and the goal 6-15 cm away from where they are
    drift         expert + slowly varying (Ornstein-Uhlenbeck) action noise, σ = 0.6
    idle          the arm never moves
    oscillate     expert for 20-60 %, then a back-and-forth sweep with no progress
    late_stall    expert for 75-95 % of its success time, then holds still (stops just short)
    smooth_random Ornstein-Uhlenbeck random actions (a random policy with inertia)
    wrong_skill   the scripted policy of this task's sibling (`metaworld_tasks.SIBLINGS`: the same
                  scene's other skill, e.g. closing the drawer it was asked to open)
Post-success modes (labelled successful by the any-step convention; scored against the expert
of the same seed, never pooled as failures):
    disturb_after expert until success, then uniform random actions
    undo_after    expert until 8 steps after success, then the expert's motion played backwards
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dream2reward.data.metaworld_tasks import ALL_TASKS, SIBLINGS
from dream2reward.foundations.errors import D2RError

Actor = Callable[[int, np.ndarray, "int | None"], np.ndarray]

ORIGINAL_MODES = ("expert", "noise", "stall", "wrong_task", "random")
NEW_FAILURE_MODES = (
    "undo",
    "reverse",
    "missed_grasp",
    "drop",
    "overshoot",
    "slow",
    "wrong_target",
    "drift",
    "idle",
    "oscillate",
    "late_stall",
    "smooth_random",
)
POST_SUCCESS_MODES = ("disturb_after", "undo_after")
# What `--modes all` means: fixed, so that the recipes of datasets made with it still reproduce.
ALL_FLAG_MODES = ORIGINAL_MODES + NEW_FAILURE_MODES + POST_SUCCESS_MODES
# Families added since (named explicitly in a recipe): the generalisation sets' wrong skill.
SKILL_MODES = ("wrong_skill",)
MODES = ALL_FLAG_MODES + SKILL_MODES


@dataclass(frozen=True)
class RolloutContext:
    task: str
    seed: int
    expert: object  # a metaworld.policies Policy
    policies: dict  # env name -> Policy class
    expert_success: int  # the expert's first-success env step on this seed (no rendering)
    noise_std: float = 1.0

    def rng(self, mode: str) -> np.random.Generator:
        # the original modes keep the original generator's seeding (mw-test reproduces)
        tag = ORIGINAL_MODES.index(mode) if mode in ORIGINAL_MODES else _crc(mode)
        return np.random.default_rng([self.seed, tag, _crc(self.task)])


def _crc(s: str) -> int:
    return zlib.crc32(s.encode())


def actor(mode: str, ctx: RolloutContext) -> Actor:
    """The actor of `mode` on this seed (deterministic: its RNG is seeded by seed, mode, task)."""
    if mode not in _BUILDERS:
        raise D2RError(f"unknown mode {mode!r}; choose from {list(MODES)}")
    return _BUILDERS[mode](ctx, ctx.rng(mode))


def _expert(ctx: RolloutContext) -> Callable[[np.ndarray], np.ndarray]:
    return lambda obs: np.asarray(ctx.expert.get_action(obs), dtype=np.float64)


def _hold(last: np.ndarray) -> np.ndarray:
    return np.array([0.0, 0.0, 0.0, last[3]])  # hold position, keep the grip


def _cut(ctx: RolloutContext, rng: np.random.Generator, lo: float, hi: float) -> int:
    return max(1, int(rng.uniform(lo, hi) * ctx.expert_success))


def _ou(rng: np.random.Generator, std: float, tau: float) -> Callable[[], np.ndarray]:
    """An Ornstein-Uhlenbeck process with stationary std `std` and correlation time `tau` steps."""
    a = np.exp(-1.0 / tau)
    state = rng.normal(0, std, 4)

    def draw() -> np.ndarray:
        nonlocal state
        state = a * state + np.sqrt(1 - a * a) * rng.normal(0, std, 4)
        return state

    return draw


def _then(ctx: RolloutContext, switch: Callable[[int, int | None], bool], after) -> Actor:
    """Expert until `switch(step, success_step)` first holds, then `after(step, obs, history)`
    where history is the list of expert actions taken so far."""
    expert = _expert(ctx)
    taken: list[np.ndarray] = []
    switched = False

    def act(step: int, obs: np.ndarray, success_step: int | None) -> np.ndarray:
        nonlocal switched
        switched = switched or switch(step, success_step)
        if not switched:
            taken.append(expert(obs))
            return taken[-1]
        return after(step, obs, taken)

    return act


def _backwards(taken: list[np.ndarray]) -> Callable[[], np.ndarray]:
    """Replay the expert's actions in reverse order with Δxyz negated, then hold."""
    i = len(taken)

    def nxt() -> np.ndarray:
        nonlocal i
        if i == 0:
            return _hold(taken[0] if taken else np.zeros(4))
        i -= 1
        a = taken[i]
        return np.array([-a[0], -a[1], -a[2], a[3]])

    return nxt


def _build_expert(ctx, rng):
    e = _expert(ctx)
    return lambda step, obs, s: e(obs)


def _build_noise(ctx, rng):
    e = _expert(ctx)
    return lambda step, obs, s: np.clip(e(obs) + rng.normal(0, ctx.noise_std, 4), -1, 1)


def _stall_at(lo: float, hi: float):
    def build(ctx, rng):
        stop = _cut(ctx, rng, lo, hi)
        return _then(ctx, lambda step, s: step > stop, lambda step, obs, taken: _hold(taken[-1]))

    return build


def _build_wrong_task(ctx, rng):
    others = [t for t in ALL_TASKS if t != ctx.task]
    wrong = ctx.policies[others[int(rng.integers(len(others)))]]()
    return lambda step, obs, s: wrong.get_action(obs)


def _build_wrong_skill(ctx, rng):
    sibling = ctx.policies[SIBLINGS[ctx.task]]()
    return lambda step, obs, s: sibling.get_action(obs)


def _build_random(ctx, rng):
    return lambda step, obs, s: rng.uniform(-1, 1, 4)


def _build_undo(ctx, rng):
    stop = _cut(ctx, rng, 0.4, 0.8)
    back: list = []

    def after(step, obs, taken):
        if not back:
            back.append(_backwards(taken))
        return back[0]()

    return _then(ctx, lambda step, s: step > stop, after)


def _build_reverse(ctx, rng):
    e = _expert(ctx)

    def act(step, obs, s):
        a = e(obs)
        return np.array([-a[0], -a[1], -a[2], a[3]])

    return act


def _build_missed_grasp(ctx, rng):
    e = _expert(ctx)
    return lambda step, obs, s: np.array([*e(obs)[:3], -1.0])


def _build_drop(ctx, rng):
    e = _expert(ctx)
    hold_for = int(rng.integers(4, 21))
    closed = 0

    def act(step, obs, s):
        nonlocal closed
        a = e(obs)
        if closed >= hold_for:
            return np.array([*a[:3], -1.0])
        closed = closed + 1 if a[3] > 0 else 0
        return a

    return act


def _build_overshoot(ctx, rng):
    stop = _cut(ctx, rng, 0.6, 0.9)

    def after(step, obs, taken):
        d = taken[-1][:3]
        n = float(np.linalg.norm(d))
        d = d / n if n > 1e-6 else np.array([0.0, 0.0, 1.0])
        return np.array([*d, taken[-1][3]])

    return _then(ctx, lambda step, s: step > stop, after)


def _build_slow(ctx, rng):
    e = _expert(ctx)

    def act(step, obs, s):
        a = e(obs)
        return np.array([*(0.3 * a[:3]), a[3]])

    return act


def _build_wrong_target(ctx, rng):
    angle = rng.uniform(0, 2 * np.pi)
    dist = rng.uniform(0.06, 0.15)
    shift = np.array([dist * np.cos(angle), dist * np.sin(angle), 0.0])

    def act(step, obs, s):
        seen = np.array(obs, dtype=np.float64, copy=True)
        seen[4:7] += shift  # the first object's position
        seen[-3:] += shift  # the goal position
        return np.asarray(ctx.expert.get_action(seen), dtype=np.float64)

    return act


def _build_drift(ctx, rng):
    e, noise = _expert(ctx), _ou(rng, 0.6, 20.0)
    return lambda step, obs, s: np.clip(e(obs) + noise(), -1, 1)


def _build_idle(ctx, rng):
    return lambda step, obs, s: np.zeros(4)


def _build_oscillate(ctx, rng):
    stop = _cut(ctx, rng, 0.2, 0.6)
    axis = rng.normal(0, 1, 3)
    axis /= np.linalg.norm(axis)
    period = int(rng.integers(16, 40))

    def after(step, obs, taken):
        return np.array([*(np.sin(2 * np.pi * step / period) * axis), taken[-1][3]])

    return _then(ctx, lambda step, s: step > stop, after)


def _build_smooth_random(ctx, rng):
    noise = _ou(rng, 0.7, 15.0)
    return lambda step, obs, s: np.clip(noise(), -1, 1)


def _build_disturb_after(ctx, rng):
    return _then(ctx, lambda step, s: s is not None, lambda step, obs, taken: rng.uniform(-1, 1, 4))


def _build_undo_after(ctx, rng):
    back: list = []

    def after(step, obs, taken):
        if not back:
            back.append(_backwards(taken))
        return back[0]()

    return _then(ctx, lambda step, s: s is not None and step > s + 8, after)


_BUILDERS: dict[str, Callable[[RolloutContext, np.random.Generator], Actor]] = {
    "expert": _build_expert,
    "noise": _build_noise,
    "stall": _stall_at(0.2, 0.6),
    "wrong_task": _build_wrong_task,
    "wrong_skill": _build_wrong_skill,
    "random": _build_random,
    "undo": _build_undo,
    "reverse": _build_reverse,
    "missed_grasp": _build_missed_grasp,
    "drop": _build_drop,
    "overshoot": _build_overshoot,
    "slow": _build_slow,
    "wrong_target": _build_wrong_target,
    "drift": _build_drift,
    "idle": _build_idle,
    "oscillate": _build_oscillate,
    "late_stall": _stall_at(0.75, 0.95),
    "smooth_random": _build_smooth_random,
    "disturb_after": _build_disturb_after,
    "undo_after": _build_undo_after,
}
