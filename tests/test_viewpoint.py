"""Camera placements (data.viewpoint): the orbit camera's geometry, the recipe's specs, and a
Meta-World dataset rendered from several viewpoints and wordings (sim)."""

from __future__ import annotations

import ctypes.util

import numpy as np
import pytest

from dream2reward.data.dataset import Dataset
from dream2reward.data.metaworld_tasks import SIBLINGS
from dream2reward.data.viewpoint import (
    LOOKAT,
    NAMED,
    ORBITS,
    Viewpoint,
    ViewSpec,
    recorded_kind,
    trained_viewpoints,
)
from dream2reward.data.wordings import wordings
from dream2reward.foundations.errors import D2RError


def rotation(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@pytest.mark.parametrize("az,el,d", [(225, 20, 1.8), (0, 45, 1.3), (90, 70, 2.5), (300, 10, 2)])
def test_orbit_camera_looks_at_its_point_with_image_y_down(az, el, d):
    v = Viewpoint(None, az, el, d)
    pos, q = v.pose()
    assert np.linalg.norm(pos - np.array(LOOKAT)) == pytest.approx(d)
    assert pos[2] - LOOKAT[2] == pytest.approx(d * np.sin(np.radians(el)))
    r = rotation(q)
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-9)
    look = (np.array(LOOKAT) - pos) / d
    assert np.allclose(-r[:, 2], look, atol=1e-9)  # MuJoCo cameras look along -z
    assert r[2, 1] < 0  # +y points down the image, like Meta-World's cameras (frames flipped)
    assert abs(r[2, 0]) < 1e-9  # no roll: the image's x axis is horizontal


def test_view_specs_parse_choose_and_record():
    assert ViewSpec.parse("corner2").fixed == Viewpoint("corner2")
    fixed = ViewSpec.parse("orbit:270,30,1.5")
    assert fixed.fixed.azimuth == 270 and str(fixed) == str(fixed.fixed)
    spec = ViewSpec.parse("orbit")
    a = spec.choose("reach-v3", 3, "short")
    assert a == spec.choose("reach-v3", 3, "short")  # one pose per task, seed and protocol
    assert a != spec.choose("reach-v3", 4, "short") != spec.choose("reach-v3", 3, "fixed")
    for seed in range(40):
        for kind, dist in ORBITS.items():
            v = ViewSpec.parse(kind).choose("door-open-v3", seed, "short")
            assert dist.elevation[0] <= v.elevation <= dist.elevation[1]
            assert dist.distance[0] <= v.distance <= dist.distance[1]
            assert dist.fovy[0] <= v.fovy <= dist.fovy[1]
            assert str(v).startswith("orbit:")
    with pytest.raises(D2RError, match="orbit:AZIMUTH,ELEVATION,DISTANCE"):
        ViewSpec.parse("kitchen")
    with pytest.raises(D2RError, match="distance"):
        Viewpoint(None, 0, 20, 9.0)
    assert recorded_kind({}, "metaworld/reach-v3/expert") == "corner"
    assert recorded_kind({"viewpoint_kind": "orbit"}, "metaworld/x") == "orbit"
    assert recorded_kind({}, "folder") == "dataset"
    assert trained_viewpoints({}) == ["corner"]  # every checkpoint before the record
    assert trained_viewpoints({"viewpoints": ["corner", "orbit"]}) == ["corner", "orbit"]
    assert set(NAMED) >= {"corner", "corner2", "corner3", "corner4", "topview"}


def test_every_task_has_a_sibling_skill_of_another_task():
    from dream2reward.data.metaworld_tasks import ALL_TASKS

    assert set(SIBLINGS) == set(ALL_TASKS)
    assert all(s in ALL_TASKS and s != t for t, s in SIBLINGS.items())
    assert SIBLINGS["drawer-open-v3"] == "drawer-close-v3"


def test_wrong_skill_runs_the_siblings_policy():
    from dream2reward.data.rollout_modes import ALL_FLAG_MODES, MODES, RolloutContext, actor

    assert "wrong_skill" in MODES and "wrong_skill" not in ALL_FLAG_MODES  # 'all' unchanged

    class Policy:
        def __init__(self, name):
            self.name = name

        def get_action(self, obs):
            return np.full(4, {"drawer-open-v3": 0.5, "drawer-close-v3": -0.5}[self.name])

    policies = {t: (lambda t=t: Policy(t)) for t in ("drawer-open-v3", "drawer-close-v3")}
    ctx = RolloutContext("drawer-open-v3", 0, Policy("drawer-open-v3"), policies, 50)
    assert np.all(actor("wrong_skill", ctx)(1, np.zeros(39), None) == -0.5)


osmesa = pytest.mark.skipif(
    ctypes.util.find_library("OSMesa") is None, reason="needs OSMesa: apt-get install -y libosmesa6"
)


@pytest.mark.sim
@osmesa
def test_metaworld_viewpoints_and_wordings_are_the_recipe(tmp_path):
    from dream2reward.cli.main import main

    args = ["data", "metaworld", "--tasks", "reach-v3", "--seeds-per-task", "2"]
    args += ["--seed-start", "7", "--resolution", "48", "--frame-interval", "10"]
    args += ["--tail-steps", "4", "--modes", "expert,wrong_skill", "--wordings", "train"]
    assert main([*args, "--out", str(tmp_path / "a"), "--viewpoints", "orbit,corner2"]) == 0
    ds = Dataset(tmp_path / "a")
    recs = {r.id: r for r in ds}
    assert len(recs) == 4
    kinds = {r.model_extra["viewpoint_kind"] for r in recs.values()}
    assert kinds <= {"orbit", "corner2"}
    for seed in (7, 8):  # the expert and its failure share the seed's viewpoint and text
        e, w = recs[f"reach-expert-s00000{seed}"], recs[f"reach-wrong_skill-s00000{seed}"]
        assert e.model_extra["viewpoint"] == w.model_extra["viewpoint"]
        assert e.task == w.task and e.task in wordings("reach-v3", "train")
        assert e.model_extra["wordings"] == "train" and w.success is False
    # the same seed from the default corner camera: other pixels, same motion
    assert main([*args, "--out", str(tmp_path / "b")]) == 0
    corner = Dataset(tmp_path / "b")
    orbit_id = next(i for i, r in recs.items() if r.model_extra["viewpoint_kind"] == "orbit")
    c = {r.id: r for r in corner}[orbit_id]
    assert "viewpoint" not in c.model_extra  # the default recipe's records are as before
    a_ep, c_ep = ds.load(recs[orbit_id]), corner.load(c)
    assert a_ep.frames.shape == c_ep.frames.shape and not np.array_equal(a_ep.frames, c_ep.frames)
    assert np.array_equal(a_ep.steps.observations, c_ep.steps.observations)
    # an orbit pose moves the corner camera of an env; the corner camera's own pose comes
    # back for the next rollout from `corner` in the same env (bitwise the same frame)
    from dream2reward.data.metaworld import Camera, GeneratorConfig, _Sim

    sim = _Sim("reach-v3", 7, GeneratorConfig(tasks=("reach-v3",)))
    try:
        cam = Camera(10, 48, 48)
        shots = []
        for view in (Viewpoint("corner"), Viewpoint(None, 90, 30, 1.5), Viewpoint("corner")):
            env = sim.env(cam, view)
            env.reset(seed=0)
            shots.append(sim._frame(env))
        assert np.array_equal(shots[0], shots[2]) and not np.array_equal(shots[0], shots[1])
    finally:
        sim.close()


def test_d2r_info_lists_what_a_checkpoint_was_trained_on(tmp_path, capsys):
    import json

    from conftest import write_tiny_checkpoint
    from dream2reward.cli.main import main

    meta = {"tasks": ["open the door", "get the door open"], "viewpoints": ["corner", "orbit"]}
    ckpt = write_tiny_checkpoint(tmp_path / "m", meta={**meta, "train_episodes": 7})
    assert main(["info", "--model", str(ckpt), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["tasks"] == meta["tasks"] and info["viewpoints"] == ["corner", "orbit"]
    assert info["episodes"] == 7 and info["model_version"].startswith("m@")
    assert main(["info", "--model", str(ckpt)]) == 0
    text = capsys.readouterr().out
    assert "orbit (azimuth 0-360, elevation 20-55 deg, 1.3-2 m)" in text
    assert "get the door open" in text and "7 successful demonstrations" in text
