"""Meta-World v3 demonstration and labelled-rollout generator (`d2r data metaworld`).

Frames come from the `corner` camera, rendered offscreen by MuJoCo through OSMesa and
flipped upright. A camera keeps one frame every `frame_interval` env steps, starting with
the frame after reset, at its own size; timestamps are simulated seconds (frame_skip 5 ×
2.5 ms = 12.5 ms per env step), so `frame_interval=3` gives 26.7 fps, 5 gives 16, 8 gives 10.
Rendering changes the simulator's state, so the camera is part of a dataset's recipe.

Episode protocols (every mode of a seed runs the same number of env steps in a protocol):
    short   the expert is first run without rendering; its first-success step plus a tail
            (`tail_steps`, or drawn per seed from [tail_steps, tail_steps_max]) is the length
    fixed   `episode_steps` env steps whatever happens (an RL horizon: the expert keeps
            acting after success)
Seeds on which the expert itself fails (unrendered) are skipped.

Modes are the rollout families of `dream2reward.data.rollout_modes`. With `split_modes`, each
seed records the expert in every protocol, each failure mode in one protocol (chosen by a hash
of task, seed and mode, so every mode appears in every protocol across a dataset) and the
post-success modes in `fixed` only; otherwise every mode in every protocol.
`failures_per_seed` keeps a window of the failure modes per seed, rotating with task and seed.
The camera of a (task, seed, protocol) is one of `cameras`, chosen by a hash of the three, and
so is its viewpoint: one of `viewpoints` (`dream2reward.data.viewpoint`: a named camera, an orbit
pose, or a distribution one pose is drawn from); every mode of a seed and protocol shares it.
The instruction of each episode is one of the wordings of `wordings` (`dream2reward.data.
wordings`), drawn the same way; `canonical` is `metaworld_tasks.INSTRUCTIONS`.

Every episode also records its env steps (observations, the clipped actions, the env's reward
and success flag per step: `data.steps`), so a dataset serves offline RL too.

Label: `success` is the environment's own flag set at any step of the episode (the
benchmark convention: door-open's flag stays on for only a few steps). The mode is recorded
in `mode` and `source`, never used as a label.

Determinism: configuration `seed` selects Meta-World task `seed % 50` of
`MT1(env, seed=seed // 50)`; every random choice is seeded from (seed, mode, task).
"""

from __future__ import annotations

import os
import re
import zlib
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from dream2reward.data import provenance
from dream2reward.data.dataset import DatasetWriter
from dream2reward.data.episode import Episode
from dream2reward.data.metaworld_tasks import ALL_TASKS, INSTRUCTIONS
from dream2reward.data.rollout_modes import MODES, POST_SUCCESS_MODES, RolloutContext, actor
from dream2reward.data.steps import Steps
from dream2reward.data.viewpoint import Viewpoint, ViewSpec
from dream2reward.data.wordings import SPLITS, wordings
from dream2reward.foundations.errors import D2RError

SECONDS_PER_STEP = 5 * 0.0025
HORIZON = 500  # Meta-World's own episode limit (max_path_length), env steps
PROTOCOLS = ("short", "fixed")


@dataclass(frozen=True)
class Camera:
    """Where frames come from: one every `frame_interval` env steps, `width`×`height` pixels."""

    frame_interval: int = 3
    width: int = 224
    height: int = 224

    @classmethod
    def parse(cls, text: str) -> Camera:
        """'3:224' (square) or '5:640x480' (interval:width[xheight])."""
        m = re.fullmatch(r"\s*(\d+):(\d+)(?:x(\d+))?\s*", text)
        if not m:
            raise D2RError(f"camera {text!r}: expected INTERVAL:SIZE or INTERVAL:WxH (5:640x480)")
        w = int(m[2])
        return cls(int(m[1]), w, int(m[3] or w))

    @property
    def fps(self) -> float:
        return 1.0 / (self.frame_interval * SECONDS_PER_STEP)

    def __str__(self) -> str:
        return f"{self.frame_interval}:{self.width}x{self.height}"


@dataclass(frozen=True)
class GeneratorConfig:
    # Meta-World env names (keys of INSTRUCTIONS).
    tasks: tuple[str, ...] = ALL_TASKS
    # Configuration seeds per task: seed_start .. seed_start + seeds_per_task - 1.
    seeds_per_task: int = 10
    seed_start: int = 0
    # Rollout modes to record for every seed (see dream2reward.data.rollout_modes).
    modes: tuple[str, ...] = ("expert",)
    # Cameras (one is chosen per task, seed and protocol); default one 224 px at 26.7 fps.
    cameras: tuple[Camera, ...] = (Camera(),)
    # Viewpoints (one spec chosen per task, seed and protocol; see module docstring).
    viewpoints: tuple[ViewSpec, ...] = (ViewSpec("corner", Viewpoint("corner")),)
    # Instruction wordings each episode's text is drawn from (`wordings.SPLITS`).
    wordings: str = "canonical"
    # Episode protocols to record (see module docstring).
    protocols: tuple[str, ...] = ("short",)
    # Env steps recorded after the expert's first success (short protocol) ...
    tail_steps: int = 16
    # ... or, when set, drawn per seed uniformly from [tail_steps, tail_steps_max].
    tail_steps_max: int | None = None
    # Env steps of every episode in the fixed protocol.
    episode_steps: int = 300
    # Record each failure mode in one protocol per seed instead of all (see docstring).
    split_modes: bool = False
    # When set, each seed records only this many of the failure modes (a window that rotates
    # with task and seed, so every mode appears equally often across a dataset).
    failures_per_seed: int | None = None
    # Std of the Gaussian action noise in `noise` mode.
    noise_std: float = 1.0
    # Parallel rendering processes.
    workers: int = 1

    def __post_init__(self) -> None:
        unknown = [t for t in self.tasks if t not in INSTRUCTIONS]
        if unknown:
            raise D2RError(f"unknown Meta-World tasks {unknown}; choose from {list(ALL_TASKS)}")
        bad = [m for m in self.modes if m not in MODES]
        if bad:
            raise D2RError(f"unknown modes {bad}; choose from {list(MODES)}")
        bad = [p for p in self.protocols if p not in PROTOCOLS]
        if bad or not self.protocols:
            raise D2RError(f"protocols must be among {list(PROTOCOLS)}, got {self.protocols}")
        if not 0 < self.episode_steps < HORIZON:
            raise D2RError(
                f"episode_steps must be in 1..{HORIZON - 1} (Meta-World's horizon is {HORIZON})"
            )
        if self.tail_steps_max is not None and self.tail_steps_max < self.tail_steps:
            raise D2RError("tail_steps_max must be at least tail_steps")
        if self.wordings not in SPLITS:
            raise D2RError(f"wordings must be one of {list(SPLITS)}, got {self.wordings!r}")
        if not self.viewpoints:
            raise D2RError("viewpoints: give at least one (e.g. corner)")

    def plan(self, task: str, seed: int) -> list[tuple[str, str]]:
        """The (mode, protocol) pairs recorded for one seed."""
        out = []
        failures = [m for m in self.modes if m != "expert" and m not in POST_SUCCESS_MODES]
        rot = ALL_TASKS.index(task) + seed  # rotates modes and protocols over tasks and seeds
        keep = range(len(failures))
        n = self.failures_per_seed
        if n is not None and n < len(failures):
            keep = [i for i in keep if (i - rot * n) % len(failures) < n]
        for p in self.protocols:
            if "expert" in self.modes:
                out.append(("expert", p))
        for i in keep:
            ps = self.protocols
            if self.split_modes:
                ps = (ps[zlib.crc32(f"{task}/{seed}/{failures[i]}".encode()) % len(ps)],)
            out += [(failures[i], p) for p in ps]
        for m in self.modes:
            if m in POST_SUCCESS_MODES:
                ps = [p for p in self.protocols if p == "fixed"] or list(self.protocols)
                out += [(m, p) for p in ps]
        return out

    def camera(self, task: str, seed: int, protocol: str) -> Camera:
        return self.cameras[zlib.crc32(f"{task}/{seed}/{protocol}".encode()) % len(self.cameras)]

    def viewpoint(self, task: str, seed: int, protocol: str) -> tuple[ViewSpec, Viewpoint]:
        h = zlib.crc32(f"{task}/{seed}/{protocol}/viewpoint".encode())
        spec = self.viewpoints[h % len(self.viewpoints)]
        return spec, spec.choose(task, seed, protocol)

    def instruction(self, task: str, seed: int, protocol: str) -> str:
        texts = wordings(task, self.wordings)
        return texts[zlib.crc32(f"{task}/{seed}/{protocol}/wording".encode()) % len(texts)]


def generate(cfg: GeneratorConfig, out: str | Path, progress: bool = True) -> int:
    """Write episodes into dataset `out` (resuming: ids already present are skipped)."""
    from tqdm import tqdm

    writer = DatasetWriter(out)
    jobs = [
        (task, seed)
        for task in cfg.tasks
        for seed in range(cfg.seed_start, cfg.seed_start + cfg.seeds_per_task)
        if not all(episode_id(task, m, seed, p) in writer for m, p in cfg.plan(task, seed))
    ]
    written = 0
    bar = tqdm(total=len(jobs), desc="meta-world", unit="seed", disable=not progress)
    try:
        with ProcessPoolExecutor(cfg.workers) if cfg.workers > 1 else _Inline() as pool:
            for episodes in pool.map(_render_seed, [cfg] * len(jobs), *zip(*jobs, strict=True)):
                for ep, extra in episodes:
                    if ep.id not in writer:
                        writer.add(ep, **extra)
                        written += 1
                bar.update(1)
    finally:  # what rendered the episodes this run wrote, even if it stopped part-way
        bar.close()
        if written:
            recipe = asdict(cfg) | {"cameras": [str(c) for c in cfg.cameras]}
            recipe["viewpoints"] = [str(v) for v in cfg.viewpoints]
            provenance.record(out, {"generator": "metaworld", **recipe}, written)
    return written


def configuration(seed: int) -> tuple[int, int]:
    """Configuration seed -> (MT1 seed, task index): seed s is `MT1(env, seed=s // 50)
    .train_tasks[s % 50]`, so seeds 50k..50k+49 share one MT1 seed."""
    return seed // 50, seed % 50


def episode_id(task: str, mode: str, seed: int, protocol: str = "short") -> str:
    tag = "" if protocol == "short" else f"-{protocol}"
    return f"{task.removesuffix('-v3')}-{mode}{tag}-s{seed:06d}"


def _render_seed(cfg: GeneratorConfig, task: str, seed: int) -> list[tuple[Episode, dict]]:
    """All planned (mode, protocol) rollouts of one (task, seed); [] when the expert fails."""
    sim = _Sim(task, seed, cfg)
    try:
        return _rollouts(cfg, task, seed, sim)
    finally:
        sim.close()  # frees the GL contexts now, not at interpreter exit (after OSMesa is gone)


def _rollouts(cfg: GeneratorConfig, task: str, seed: int, sim: _Sim) -> list[tuple[Episode, dict]]:
    success_step = sim.expert_success()
    if success_step is None:
        return []
    tail = cfg.tail_steps
    if cfg.tail_steps_max is not None:
        rng = np.random.default_rng([seed, 1_000_003, zlib.crc32(task.encode())])
        tail = int(rng.integers(cfg.tail_steps, cfg.tail_steps_max + 1))
    lengths = {"short": min(success_step + tail, HORIZON - 1), "fixed": cfg.episode_steps}
    ctx = RolloutContext(task, seed, sim.expert, sim.policies, success_step, cfg.noise_std)
    out = []
    for mode, protocol in cfg.plan(task, seed):
        cam = cfg.camera(task, seed, protocol)
        spec, view = cfg.viewpoint(task, seed, protocol)
        text = cfg.instruction(task, seed, protocol)
        ep = sim.rollout(mode, protocol, lengths[protocol], cam, view, text, ctx)
        extra = {"fps": cam.fps, "mode": mode, "protocol": protocol, "camera": str(cam)}
        if cfg.viewpoints != GeneratorConfig.viewpoints:  # earlier datasets' records unchanged
            extra |= {"viewpoint": str(view), "viewpoint_kind": spec.kind}
        if cfg.wordings != "canonical":
            extra |= {"wordings": cfg.wordings}
        extra |= {"env": task, "seed": seed}  # the configuration, see `configuration`
        out.append((ep, extra))
    return out


class _Sim:
    def __init__(self, task: str, seed: int, cfg: GeneratorConfig):
        os.environ.update(provenance.gl_env())  # the backend provenance records
        import warnings

        warnings.filterwarnings("ignore")
        import metaworld
        from metaworld.policies import ENV_POLICY_MAP

        self.task, self.seed, self.cfg = task, seed, cfg
        mt1_seed, index = configuration(seed)
        self.mt_task = metaworld.MT1(task, seed=mt1_seed).train_tasks[index]
        self.envs: dict[tuple[int, int, str], object] = {}
        self.corner: dict[int, tuple] = {}  # env id -> the corner camera's own pos, quat, fovy
        self.policies = ENV_POLICY_MAP
        self.expert = ENV_POLICY_MAP[task]()

    def env(self, cam: Camera, view: Viewpoint = Viewpoint("corner")):
        """The env rendering `cam` from `view`: an orbit pose is the `corner` camera moved."""
        name = view.name or "corner"
        key = (cam.width, cam.height, name)
        if key not in self.envs:
            from metaworld.env_dict import ALL_V3_ENVIRONMENTS

            env = ALL_V3_ENVIRONMENTS[self.task](
                render_mode="rgb_array", camera_name=name, width=cam.width, height=cam.height
            )
            env.set_task(self.mt_task)
            self.envs[key] = env
            if name == "corner":
                m, i = env.unwrapped.model, self._corner_id(env)
                self.corner[id(env)] = (m.cam_pos[i].copy(), m.cam_quat[i].copy(), m.cam_fovy[i])
        env = self.envs[key]
        if name == "corner":  # set (or restore) the corner camera's pose for this rollout
            m, i = env.unwrapped.model, self._corner_id(env)
            pos, quat, fovy = self.corner[id(env)]
            if view.name is None:
                pos, quat = view.pose()
                fovy = view.fovy
            m.cam_pos[i], m.cam_quat[i], m.cam_fovy[i] = pos, quat, fovy
        return env

    @staticmethod
    def _corner_id(env) -> int:
        import mujoco

        return mujoco.mj_name2id(env.unwrapped.model, mujoco.mjtObj.mjOBJ_CAMERA, "corner")

    def close(self) -> None:
        for env in self.envs.values():
            env.close()
        self.envs.clear()

    def expert_success(self) -> int | None:
        """The expert's first-success env step on this seed, run without rendering."""
        env = self.env(self.cfg.camera(self.task, self.seed, self.cfg.protocols[0]))
        obs, _ = env.reset()
        for step in range(1, env.max_path_length):
            obs, _, _, _, info = env.step(self.expert.get_action(obs))
            if info["success"]:
                return step
        return None

    def rollout(
        self,
        mode: str,
        protocol: str,
        length: int,
        cam: Camera,
        view: Viewpoint,
        text: str,
        ctx: RolloutContext,
    ) -> Episode:
        env = self.env(cam, view)
        act = actor(mode, ctx)
        low, high = env.action_space.low, env.action_space.high
        obs, _ = env.reset()
        frames, frame_steps, success_step = [self._frame(env)], [0], None
        observations, actions, rewards, success = [obs], [], [], []
        for step in range(1, length + 1):
            action = np.clip(act(step, obs, success_step), low, high)
            obs, reward, _, _, info = env.step(action)  # Meta-World clips to the same bounds
            observations.append(obs)
            actions.append(action)
            rewards.append(reward)
            success.append(bool(info["success"]))
            if success_step is None and info["success"]:
                success_step = step
            if step % cam.frame_interval == 0:
                frames.append(self._frame(env))
                frame_steps.append(step)
        truncations = np.zeros(length, bool)
        truncations[-1] = True  # the protocol's horizon is a time limit, not a terminal state
        return Episode(
            id=episode_id(self.task, mode, self.seed, protocol),
            task=text,
            frames=np.stack(frames),
            timestamps=np.array(frame_steps) * SECONDS_PER_STEP,
            success=success_step is not None,
            source=f"metaworld/{self.task}/{mode}",
            steps=Steps(
                observations=np.asarray(observations, np.float32),
                actions=np.asarray(actions, np.float64),
                timestamps=np.arange(length + 1) * SECONDS_PER_STEP,
                terminations=np.zeros(length, bool),
                truncations=truncations,
                rewards=np.asarray(rewards, np.float64),
                success=np.asarray(success),
            ),
        )

    @staticmethod
    def _frame(env) -> np.ndarray:
        return np.ascontiguousarray(env.render()[::-1])  # offscreen frames are upside down


class _Inline:
    """A stand-in for a process pool that runs jobs in this process."""

    def __enter__(self) -> _Inline:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def map(self, fn, *iterables) -> Iterator:
        return map(fn, *iterables)
