"""The rollout families (data.rollout_modes) against a toy expert, and the evaluation breakdown."""

from __future__ import annotations

import numpy as np
import pytest

from dream2reward.data.rollout_modes import MODES, RolloutContext, actor
from dream2reward.evaluation.breakdown import breakdown, direction, hold, post_success


class LineExpert:
    """A scripted policy: move +x at speed 0.5, close the gripper from step 3 on."""

    def __init__(self):
        self.calls = 0

    def get_action(self, obs):
        self.calls += 1
        return np.array([0.5, 0.0, 0.0, 1.0 if self.calls >= 3 else -1.0], np.float32)


def ctx(success_at: int = 20) -> RolloutContext:
    from dream2reward.data.metaworld_tasks import ALL_TASKS

    policies = dict.fromkeys(ALL_TASKS, LineExpert)
    return RolloutContext("reach-v3", 7, LineExpert(), policies, success_at)


def run(mode: str, steps: int = 40, success_step: int | None = None) -> np.ndarray:
    act = actor(mode, ctx())
    obs = np.zeros(39)
    return np.array(
        [
            act(t, obs, success_step if success_step and t > success_step else None)
            for t in range(1, steps + 1)
        ]
    )


@pytest.mark.parametrize("mode", MODES)
def test_every_mode_is_deterministic_and_bounded(mode):
    a, b = run(mode), run(mode)
    assert a.shape == (40, 4) and np.array_equal(a, b)
    assert np.all(np.abs(a) <= 1.0 + 1e-9)


def test_undo_plays_the_expert_backwards_then_holds():
    a = run("undo", steps=60)
    cut = int(np.argmax(a[:, 0] < 0))  # first step moving back
    assert 8 <= cut <= 16  # 40-80 % of the expert's success step (20)
    assert np.all(a[cut : 2 * cut, 0] == -0.5)  # the same motion, negated, as long again
    assert np.all(a[2 * cut :, :3] == 0)


def test_drop_releases_after_holding_and_missed_grasp_never_closes():
    d = run("drop")
    closed = np.flatnonzero(d[:, 3] > 0)
    assert len(closed) >= 4 and d[-1, 3] == -1.0 and np.all(d[closed[-1] + 1 :, 3] == -1.0)
    assert np.all(run("missed_grasp")[:, 3] == -1.0)


def test_post_success_modes_follow_the_rollouts_own_success():
    e, dist = run("expert", success_step=10), run("disturb_after", success_step=10)
    assert np.array_equal(e[:10], dist[:10]) and not np.array_equal(e[10:], dist[10:])
    assert np.array_equal(run("disturb_after"), run("expert"))  # never succeeded: expert only
    undo = run("undo_after", success_step=10)
    assert np.array_equal(undo[:18], e[:18]) and undo[18, 0] == -0.5


def test_unknown_mode_is_refused():
    from dream2reward.foundations.errors import D2RError

    with pytest.raises(D2RError, match="unknown mode"):
        actor("teleport", ctx())


def _meta(mode, protocol="short", task="t0", seed="1"):
    return {"mode": mode, "protocol": protocol, "camera": "3:224x224", "task": task, "seed": seed,
            "viewpoint": "corner", "wording": "canonical"}  # fmt: skip


def test_breakdown_pools_without_post_success_and_pairs_them():
    meta = [
        _meta("expert"),
        _meta("stall"),
        _meta("expert", "fixed"),
        _meta("idle", "fixed"),
        _meta("disturb_after", "fixed"),
    ]
    success = np.array([True, False, True, False, True])
    means = {"Dream2Reward": np.array([0.5, 0.1, 0.4, -0.2, 0.0])}
    b = breakdown(means, success, meta)
    assert b["protocol"]["short"]["Dream2Reward"] == 1.0
    assert b["family"]["stall"]["episodes"] == 1 and b["family"]["idle"]["Dream2Reward"] == 1.0
    assert "disturb_after" not in b["family"]  # labelled successful: never pooled
    ps = post_success(means, meta)["disturb_after"]
    assert ps["pairs"] == 1 and ps["Dream2Reward"]["expert_higher"] == 1.0
    h = hold(means["Dream2Reward"], success, meta)
    assert list(h.values()) == [0.4, 0.0, -0.2]
    d = direction({"Dream2Reward": [0.3, 0.2]}, {"Dream2Reward": [-0.1, 0.25]})
    assert d["Dream2Reward"]["auc"] == 0.75
