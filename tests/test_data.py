"""Dataset format, readers, labelling, and the Meta-World generator."""

from __future__ import annotations

import ctypes.util
import importlib.util
import json
import shutil

import h5py
import numpy as np
import pytest

from conftest import moving_square, write_tiny_checkpoint
from dream2reward.cli.main import main
from dream2reward.data import Dataset, DatasetWriter, Episode, provenance, uniform_timestamps
from dream2reward.data.readers import import_hdf5, import_video_folder
from dream2reward.data.video import write_mp4, write_npz
from dream2reward.foundations.errors import DataError
from dream2reward.model.reward_model import RewardModel


def test_writer_reader_round_trip(tmp_path):
    w = DatasetWriter(tmp_path)
    f = moving_square(6)
    ts = np.array([0.0, 0.05, 0.11, 0.2, 0.21, 0.3])
    w.add(Episode("a", "push", f, ts, success=True, source="unit"))
    w.add(Episode("b", "pull", f[:3], uniform_timestamps(3, 10), success=None), fps=10.0)
    ds = Dataset(tmp_path)
    assert [r.id for r in ds] == ["a", "b"] and ds.tasks == ["pull", "push"]
    a = ds.load(ds.records[0])
    assert np.array_equal(a.frames, f) and np.array_equal(a.timestamps, ts) and a.success is True
    assert ds.records[1].success is None and ds.records[1].fps == 10.0
    with pytest.raises(DataError, match="already present"):
        w.add(Episode("a", "push", f, ts))


def test_bad_index_lines_name_the_line(tmp_path):
    (tmp_path / "episodes.jsonl").write_text(
        '{"id": "x", "task": "t", "path": "x.npz"}\n{"id": 1}\n'
    )
    with pytest.raises(DataError, match=r"episodes\.jsonl:2"):
        Dataset(tmp_path)
    with pytest.raises(DataError, match="missing"):
        Dataset(tmp_path / "nope")


def test_video_folder_import_skips_bad_files(tmp_path):
    src = tmp_path / "videos"
    src.mkdir()
    write_mp4(src / "ep1.mp4", moving_square(8), fps=15)
    write_npz(src / "ep2.npz", moving_square(5), np.arange(5) / 10)
    (src / "broken.mp4").write_bytes(b"\x00" * 64)
    rep = import_video_folder(src, tmp_path / "ds", task="push the square")
    assert rep.written == 2 and len(rep.skipped) == 1 and "broken.mp4" in rep.skipped[0]
    ds = Dataset(tmp_path / "ds")
    ep1 = ds.load(next(r for r in ds if r.id == "ep1"))
    assert ep1.frames.shape == (8, 64, 64, 3) and ep1.timestamps[1] == pytest.approx(1 / 15)
    assert ds.load(next(r for r in ds if r.id == "ep2")).timestamps[-1] == pytest.approx(0.4)
    # the records keep the rate (the video's; the npz's even timestamps), which `d2r train`
    # takes as the model grid: a folder import trains without --fps
    assert {r.id: r.fps for r in ds} == {"ep1": 15.0, "ep2": 10.0}
    (run,) = provenance.read(tmp_path / "ds")  # where the episodes came from, and the decoders
    assert run["recipe"] == {
        "generator": "folder",
        "src": str(src.resolve()),
        "task": "push the square",
        "fps": None,
        "success": None,
    }
    assert run["episodes"] == 2 and run["versions"]["opencv-python-headless"]
    assert "gl_driver" not in run  # nothing was rendered
    again = import_video_folder(src, tmp_path / "ds", task="push the square")  # a resume
    assert again.written == 0 and again.present == 2 and len(again.skipped) == 1
    assert len(provenance.read(tmp_path / "ds")) == 1  # a resume that writes nothing: no line
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DataError, match="no video"):
        import_video_folder(empty, tmp_path / "ds2", task="x")


def _hdf5(path, demos, camera="agentview_rgb", instruction="open the drawer"):
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        if instruction:
            data.attrs["problem_info"] = json.dumps({"language_instruction": instruction})
        for name, frames in demos.items():
            obs = data.create_group(f"{name}/obs")
            if frames is not None:
                obs.create_dataset(camera, data=frames)


def test_hdf5_import_libero_layout(tmp_path):
    p = tmp_path / "demo.hdf5"
    _hdf5(
        p,
        {
            "demo_0": moving_square(7),
            "demo_1": moving_square(4, seed=2),
            "demo_2": np.zeros((3, 8, 8), np.float32),
            "demo_3": None,
        },
    )
    rep = import_hdf5(p, tmp_path / "ds", flip=True)
    assert rep.written == 2 and len(rep.skipped) == 2
    assert any("demo_2" in s and "uint8" in s for s in rep.skipped)
    assert any("demo_3" in s and "missing" in s for s in rep.skipped)
    ds = Dataset(tmp_path / "ds")
    assert ds.tasks == ["open the drawer"]
    ep = ds.load(ds.records[0])
    assert np.array_equal(ep.frames, moving_square(7)[:, ::-1])
    (run,) = provenance.read(tmp_path / "ds")
    assert run["recipe"]["generator"] == "hdf5" and run["recipe"]["flip"] is True
    assert run["recipe"]["src"] == str(p.resolve()) and run["recipe"]["task"] == "open the drawer"
    assert run["episodes"] == 2 and run["versions"]["h5py"]


def test_hdf5_errors(tmp_path):
    (tmp_path / "x.hdf5").write_bytes(b"junk")
    with pytest.raises(DataError, match="HDF5"):
        import_hdf5(tmp_path / "x.hdf5", tmp_path / "ds")
    _hdf5(tmp_path / "y.hdf5", {"demo_0": moving_square(3)}, instruction=None)
    with pytest.raises(DataError, match="--task"):
        import_hdf5(tmp_path / "y.hdf5", tmp_path / "ds")
    rep = import_hdf5(tmp_path / "y.hdf5", tmp_path / "ds", task="given")
    assert rep.written == 1
    again = import_hdf5(tmp_path / "y.hdf5", tmp_path / "ds", task="given")  # a resume
    assert again.written == 0 and again.present == 1
    assert len(provenance.read(tmp_path / "ds")) == 1  # it wrote nothing: no second line


def test_label_command_is_resumable(tiny_ckpt, tmp_path):
    w = DatasetWriter(tmp_path / "ds")
    for i in range(3):
        w.add(
            Episode(
                f"e{i}",
                "push",
                moving_square(6 + i, seed=i),
                uniform_timestamps(6 + i, 10),
                success=i != 1,
            ),
            fps=10.0,
        )
    out = tmp_path / "labels"
    assert (
        main(
            [
                "label",
                "--model",
                str(tiny_ckpt),
                "--data",
                str(tmp_path / "ds"),
                "--out",
                str(out),
                "--episodes-per-batch",
                "2",
            ]
        )
        == 0
    )
    lines = [json.loads(x) for x in (out / "index.jsonl").read_text().splitlines()]
    assert [x["id"] for x in lines] == ["e0", "e1", "e2"] and lines[1]["success"] is False
    z = np.load(out / "e2.npz")
    assert set(z.files) >= {"raw", "angular", "magnitude", "log_ratio", "normalized", "valid"}
    assert len(z["raw"]) == 8 and not z["valid"][:2].any() and z["valid"][2:].all()
    assert (
        main(
            ["label", "--model", str(tiny_ckpt), "--data", str(tmp_path / "ds"), "--out", str(out)]
        )
        == 0
    )
    assert len((out / "index.jsonl").read_text().splitlines()) == 3  # nothing redone
    # a run killed while writing the last line: that line is dropped and its episode redone
    full = (out / "index.jsonl").read_text()
    (out / "index.jsonl").write_text(full[: full.rindex("{") + 10])
    args = ["--model", str(tiny_ckpt), "--data", str(tmp_path / "ds"), "--out", str(out)]
    assert main(["label", *args]) == 0
    assert (out / "index.jsonl").read_text() == full


osmesa = pytest.mark.skipif(
    ctypes.util.find_library("OSMesa") is None, reason="needs OSMesa: apt-get install -y libosmesa6"
)


@pytest.mark.sim
@osmesa
def test_metaworld_generator_tiny_dataset(tmp_path):
    out = tmp_path / "mw"
    args = [
        "data",
        "metaworld",
        "--out",
        str(out),
        "--tasks",
        "reach-v3",
        "--seeds-per-task",
        "1",
        "--seed-start",
        "7",
        "--resolution",
        "48",
        "--frame-interval",
        "4",
        "--modes",
        "expert,random",
    ]
    assert main(args) == 0
    ds = Dataset(out)
    recs = {r.id: r for r in ds}
    assert set(recs) == {"reach-expert-s000007", "reach-random-s000007"}
    expert, rnd = recs["reach-expert-s000007"], recs["reach-random-s000007"]
    assert expert.success is True and rnd.success is False  # the env's flag, not the mode
    assert expert.task == "reach the goal position" and expert.fps == pytest.approx(20.0)
    ep = ds.load(expert)
    assert ep.frames.shape[1:] == (48, 48, 3) and len(ep) == expert.num_frames
    assert np.allclose(np.diff(ep.timestamps), 0.05)  # 4 env steps x 12.5 ms
    steps = ep.steps  # the env steps, for offline RL: frames are every 4th observation
    assert expert.env_steps == len(steps) == 4 * (len(ep) - 1)
    assert steps.observations.shape == (len(steps) + 1, 39) and steps.actions.shape[1] == 4
    assert np.abs(steps.actions).max() <= 1.0 and steps.truncations[-1]
    assert np.allclose(steps.timestamps[::4], ep.timestamps)
    assert steps.success.any() and not ds.load(rnd).steps.success.any()
    assert len(ds.load(rnd)) == len(ep)  # the same length rule for every mode of a seed
    again = tmp_path / "mw2"
    assert main([*args[:3], str(again), *args[4:]]) == 0  # deterministic by seed
    assert np.array_equal(Dataset(again).load(Dataset(again).records[0]).frames, ep.frames)
    assert main(args) == 0  # resuming a complete dataset writes nothing new
    assert len(Dataset(out)) == 2
    runs = provenance.read(out)  # one line per run that wrote episodes: what, on which stack
    assert len(runs) == 1 and runs[0]["recipe"]["tasks"] == ["reach-v3"]
    assert runs[0]["episodes"] == 2 and runs[0]["gl"] == "osmesa" and runs[0]["cpu"]
    assert runs[0]["recipe"]["cameras"] == ["4:48x48"] and runs[0]["recipe"]["seed_start"] == 7
    assert runs[0]["versions"]["mujoco"] and runs[0]["versions"]["metaworld"]
    assert runs[0]["machine"] and isinstance(runs[0]["simd"], list)
    gl = runs[0]["gl_driver"]  # the driver that rasterised the frames: Mesa and llvmpipe here
    assert "Mesa" in gl["version"] and gl["renderer"]


@pytest.mark.sim
@osmesa
def test_metaworld_protocols_cameras_and_new_modes(tmp_path):
    from dream2reward.data.metaworld import Camera, GeneratorConfig, generate

    cfg = GeneratorConfig(
        tasks=("reach-v3",),
        seeds_per_task=1,
        seed_start=7,
        modes=("expert", "idle", "reverse", "disturb_after"),
        cameras=(Camera(20, 48, 48), Camera(25, 64, 48)),
        protocols=("short", "fixed"),
        tail_steps=16,
        tail_steps_max=40,
        episode_steps=100,
        split_modes=True,
    )
    assert generate(cfg, tmp_path / "mw", progress=False) == 5
    recs = {r.id: r for r in Dataset(tmp_path / "mw")}
    # the expert in both protocols, each failure mode in one (alternating with the seed),
    # post-success modes in fixed only
    assert set(recs) == {
        "reach-expert-s000007",
        "reach-expert-fixed-s000007",
        "reach-idle-fixed-s000007",
        "reach-reverse-s000007",
        "reach-disturb_after-fixed-s000007",
    }
    ds = Dataset(tmp_path / "mw")
    fixed = recs["reach-expert-fixed-s000007"]
    cam = Camera.parse(fixed.model_extra["camera"])
    assert fixed.model_extra["protocol"] == "fixed" and fixed.fps == pytest.approx(cam.fps)
    ep = ds.load(fixed)
    assert len(ep) == 1 + 100 // cam.frame_interval
    assert ep.frames.shape[1:3] == (cam.height, cam.width)
    assert fixed.success and recs["reach-disturb_after-fixed-s000007"].success  # any-step label
    assert recs["reach-idle-fixed-s000007"].success is False  # the flag, not the mode
    short = ds.load(recs["reach-expert-s000007"])
    assert short.timestamps[-1] < ep.timestamps[-1]  # ends after success + a 16..40 step tail


def test_label_refuses_to_resume_with_another_labeller(tiny_ckpt, tmp_path, monkeypatch):
    """A rerun into an OUT labelled by another checkpoint (an upgraded default model) or with
    other settings is refused with what differs, instead of labelling nothing or mixing two
    rewards in one index; the same labeller resumes, and a copy of the checkpoint is the same.
    The rule lives in the resume step both paths share, so the library functions refuse too."""
    from dream2reward.model.checkpoint import digest
    from dream2reward.offline.labeling import label_dataset
    from dream2reward.offline.labeller import MANIFEST
    from dream2reward.offline.ray_labeling import label_dataset_on_ray

    w = DatasetWriter(tmp_path / "ds")
    for i in range(2):
        w.add(
            Episode(f"e{i}", "push", moving_square(6, seed=i), uniform_timestamps(6, 10)), fps=10.0
        )
    other = tmp_path / "other"
    write_tiny_checkpoint(other, seed=1)
    copy = tmp_path / "copy"
    shutil.copytree(tiny_ckpt, copy)
    out = tmp_path / "labels"
    base = ["label", "--data", str(tmp_path / "ds"), "--out", str(out)]
    assert main([*base, "--model", str(tiny_ckpt)]) == 0
    index = (out / "index.jsonl").read_text()
    record = json.loads((out / MANIFEST).read_text())
    assert record["checkpoint"] == str(tiny_ckpt)
    assert record["digest"] == digest(tiny_ckpt)  # the one ModelInfo.model_version ends with
    assert record["inference"]["ode_steps"] == RewardModel.load(tiny_ckpt).config.ode_steps
    assert main([*base, "--model", str(copy)]) == 0  # same bytes: resumes, nothing redone
    # the checkpoint's own value, given again, is the same labeller (effective settings count)
    assert main([*base, "--model", str(copy), "--set", "eps_num=1e-6"]) == 0
    for extra in (
        ["--model", str(other)],
        ["--model", str(tiny_ckpt), "--set", "eps_num=0.5"],
        ["--model", str(tiny_ckpt), "--step-reward", "raw"],
        ["--model", str(tiny_ckpt), "--threads", "2"],  # part of the numerics
    ):
        with pytest.raises(DataError, match="pass a new --out, or delete OUT"):
            run_label([*base, *extra])
        assert main([*base, *extra]) != 0  # the CLI prints it without a traceback
    with pytest.raises(DataError, match="labelled by another labeller"):
        label_dataset(RewardModel.load(other), tmp_path / "ds", out, progress=False)
    with monkeypatch.context() as m:  # the CLI refuses before it loads the model
        m.setattr(RewardModel, "load", classmethod(lambda *a, **k: pytest.fail("loaded")))
        with pytest.raises(DataError, match=r"threads: 1 there, 3 now"):
            run_label([*base, "--model", str(tiny_ckpt), "--threads", "3"])
    if importlib.util.find_spec("ray"):  # the Ray path makes the same record, on the driver
        assert label_dataset_on_ray(tmp_path / "ds", out, "127.0.0.1:1", copy) == 0
        with pytest.raises(DataError, match=r"\(inference eps_num: 1e-06 there, 0.5 now\)"):
            label_dataset_on_ray(  # refused before any cluster is reached (none listens there)
                tmp_path / "ds", out, "127.0.0.1:1", tiny_ckpt, inference={"eps_num": 0.5}
            )
    # the same setting given as a string (a command line) or a number is the same labeller
    label_dataset(
        RewardModel.load(tiny_ckpt, inference={"eps_num": "6e-2"}),
        tmp_path / "ds",
        tmp_path / "l2",
        progress=False,
    )
    assert (
        label_dataset(
            RewardModel.load(tiny_ckpt, inference={"eps_num": 0.06}),
            tmp_path / "ds",
            tmp_path / "l2",
            progress=False,
        )
        == 0
    )
    assert (out / "index.jsonl").read_text() == index
    with pytest.raises(DataError, match="step_reward use: normalized there, raw now"):
        run_label([*base, "--model", str(tiny_ckpt), "--step-reward", "raw"])
    # another release of the same checkpoint and settings: its reward code may differ
    (out / MANIFEST).write_text(json.dumps({**record, "dream2reward": "0.0.1"}))
    with pytest.raises(DataError, match=r"dream2reward 0\.0\.1 there, .* now"):
        run_label([*base, "--model", str(tiny_ckpt)])
    (out / MANIFEST).write_text('{"checkpoint_sha256": "0123"}')  # the first record format
    with pytest.raises(DataError, match=r"another record format \(unnumbered; this d2r writes 3\)"):
        run_label([*base, "--model", str(tiny_ckpt)])
    (out / MANIFEST).write_text(json.dumps({**record, "format": 4}))  # a later release's
    with pytest.raises(DataError, match="written by another d2r release"):
        run_label([*base, "--model", str(tiny_ckpt)])
    (out / MANIFEST).write_text("[1, 2")  # not what d2r label writes
    with pytest.raises(DataError, match="unreadable"):
        run_label([*base, "--model", str(tiny_ckpt)])
    (out / MANIFEST).unlink()  # labels from before labeller.json existed
    with pytest.raises(DataError, match=r"no labeller\.json"):
        run_label([*base, "--model", str(tiny_ckpt)])


def run_label(argv: list[str]) -> int:
    from dream2reward.cli.main import build_parser

    args = build_parser().parse_args(argv)
    return args.run(args)


@osmesa
def test_gl_driver_is_named_whatever_the_output_buffering(monkeypatch):
    """The probe's child exits without teardown; its lines must still reach the pipe."""
    pytest.importorskip("mujoco")
    monkeypatch.delenv("PYTHONUNBUFFERED", raising=False)
    monkeypatch.delenv("MUJOCO_GL", raising=False)  # the renders' default backend: osmesa
    gl = provenance.gl_driver()
    assert gl is not None and "Mesa" in gl["version"] and gl["renderer"]
    assert provenance.gl_env()["MUJOCO_GL"] == "osmesa"


def test_provenance_lines_read_back_and_a_bad_line_is_a_data_error(tmp_path):
    assert provenance.read(tmp_path) == []  # made before provenance was kept
    line = provenance.record(tmp_path, {"generator": "test"}, 3)
    assert provenance.read(tmp_path) == [line] and line["episodes"] == 3
    assert set(line["versions"]) == set(provenance.PACKAGES) and line["python"]
    with (tmp_path / provenance.PROVENANCE).open("a") as f:
        f.write("{not json\n")
    with pytest.raises(DataError, match="line 2 is not JSON"):
        provenance.read(tmp_path)
