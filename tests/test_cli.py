"""`d2r` commands end to end, through the real console entry point."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from dream2reward.cli.main import main
from dream2reward.data.video import write_mp4, write_npz


def test_score_sample_clip_writes_csv_and_plot(tiny_ckpt, tmp_path, capsys):
    out = tmp_path / "r.csv"
    assert main(["score", "--model", str(tiny_ckpt), "--out", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    # the tiny model runs a 10 fps grid, the clip is 26.7 fps: off-grid frames are invalid
    assert len(rows) == 32 and rows[0]["valid"] == "False"
    assert sum(r["valid"] == "True" for r in rows) == 11
    assert {r["grid_step"] for r in rows if r["valid"] == "True"} == {str(k) for k in range(2, 13)}
    assert set(rows[0]) >= {"raw", "angular", "magnitude", "log_ratio", "normalized", "valid"}
    png = out.with_suffix(".png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "mean raw" in capsys.readouterr().out


def test_score_mp4_with_task_to_json(tiny_ckpt, tmp_path):
    from conftest import moving_square

    clip = tmp_path / "clip.mp4"
    write_mp4(clip, moving_square(10), fps=10)
    out = tmp_path / "r.json"
    rc = main(
        [
            "score",
            str(clip),
            "--task",
            "push",
            "--model",
            str(tiny_ckpt),
            "--out",
            str(out),
            "--plot",
            "none",
        ]
    )
    assert rc == 0
    doc = json.loads(out.read_text(), parse_constant=_no_nan)  # strict JSON: NaN is null
    assert doc["task"] == "push" and len(doc["steps"]) == 10
    assert doc["steps"][0]["raw"] is None and isinstance(doc["steps"][-1]["raw"], float)


def _no_nan(name: str):
    raise AssertionError(f"{name} in JSON output: strict parsers reject it")


def test_unreadable_files_are_one_line_errors(tiny_ckpt, tmp_path, capsys):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 100)
    assert main(["score", str(bad), "--task", "x", "--model", str(tiny_ckpt)]) == 2
    err = capsys.readouterr().err
    assert "bad.mp4" in err and "Traceback" not in err
    npz = tmp_path / "e.npz"
    np.savez(npz, pixels=np.zeros(3))
    assert main(["score", str(npz), "--task", "x", "--model", str(tiny_ckpt)]) == 2
    assert "no 'frames' array" in capsys.readouterr().err
    write_npz(tmp_path / "ok.npz", np.zeros((3, 8, 8, 3), np.uint8))
    assert main(["score", str(tmp_path / "ok.npz"), "--model", str(tiny_ckpt)]) == 2
    assert "--task is required" in capsys.readouterr().err


def test_console_script_is_installed():
    """The `d2r` entry point the install puts next to this interpreter (what users type)."""
    d2r = Path(sys.executable).parent / "d2r"
    assert d2r.exists(), f"no d2r console script next to {sys.executable}"
    out = subprocess.run([str(d2r), "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "score" in out.stdout


def _parsers():
    """Every (name, parser) of `d2r`, nested commands included."""
    import argparse

    from dream2reward.cli.main import build_parser

    todo, out = [("d2r", build_parser())], []
    while todo:
        name, p = todo.pop()
        out.append((name, p))
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                todo += [(f"{name} {n}", sp) for n, sp in a.choices.items()]
    return out


def test_every_flag_has_help_and_shows_its_default():
    import argparse

    for name, p in _parsers():
        for a in p._actions:
            if isinstance(a, argparse._HelpAction | argparse._VersionAction):
                continue
            assert a.help, f"{name}: {a.option_strings or a.dest} has no help"
        text = p.format_help()
        if name == "d2r train":
            assert "optimiser steps (default: " in text and "(default: 0)" in text  # --seed 0
        if name == "d2r serve":  # settings flags: the setting's default, not argparse's
            assert "open episodes held at once (default: 1024)" in text


def test_set_help_names_every_inference_setting():
    """`--set`'s help lists by hand what ModelConfig.with_inference accepts (the parser must
    not import torch); this keeps the two the same."""
    import re

    import pytest

    from dream2reward.model.config import ModelConfig

    with pytest.raises(ValueError, match="choose from") as e:
        ModelConfig().with_inference({"no_such_setting": 1})
    accepted = set(re.findall(r"'(\w+)'", str(e.value).split("choose from")[1]))
    assert {"ode_steps", "horizon", "eps_rest"} <= accepted
    for name, p in _parsers():
        for a in p._actions:
            if "--set" in a.option_strings:
                assert all(k in a.help for k in accepted), (name, accepted)


def test_set_values_of_the_wrong_kind_are_worded_errors():
    """`--set ode_steps=abc` or `=2.5` names the setting and what it takes; 2.5 is never
    silently truncated to 2, and NaN or an infinity is no setting."""
    import pytest

    from dream2reward.model.config import ModelConfig

    cfg = ModelConfig()
    for settings, what in [
        ({"ode_steps": "abc"}, "ode_steps='abc' is not a whole number"),
        ({"ode_steps": 2.5}, "ode_steps=2.5 is not a whole number"),
        ({"horizon": "x"}, "horizon='x' is not a whole number"),
        ({"eps_num": "tiny"}, "eps_num='tiny' is not a finite number"),
        ({"eps_num": "nan"}, "eps_num='nan' is not a finite number"),
        ({"noise_scale": float("inf")}, "noise_scale=inf is not a finite number"),
        ({"readout": "foo"}, "readout='foo' is not one of full, angle, magnitude"),
        ({"ode_steps": True}, "ode_steps=True is not a whole number"),  # JSON `true`
        ({"eps_num": False}, "eps_num=False is not a finite number"),
    ]:
        with pytest.raises(ValueError, match=what):
            cfg.with_inference(settings)
    assert cfg.with_inference({"ode_steps": "4", "eps_num": "1e-6"}).ode_steps == 4
    assert cfg.with_inference({"ode_steps": 8.0}).ode_steps == 8  # a whole number as a float
    with pytest.raises(ValueError, match="ode_steps"):  # whole but out of range: the range check
        cfg.with_inference({"ode_steps": 10**400})


def test_d2r_alone_shows_the_commands_and_version_works(capsys):
    from dream2reward import __version__

    assert main([]) == 0
    out = capsys.readouterr().out
    assert "d2r serve" in out and "d2r cluster up" in out and "COMMAND" in out
    d2r = Path(sys.executable).parent / "d2r"
    v = subprocess.run([str(d2r), "--version"], capture_output=True, text=True)
    assert v.returncode == 0 and v.stdout.strip() == f"d2r {__version__}"


def test_bench_quick_and_flags_resolve_from_one_config():
    from dream2reward.benchmarks.bench import QUICK, BenchConfig
    from dream2reward.cli.bench import config
    from dream2reward.cli.main import build_parser

    parse = build_parser().parse_args
    assert config(parse(["bench"])) == BenchConfig()
    assert config(parse(["bench", "--quick"])) == QUICK
    c = config(parse(["bench", "--quick", "--concurrency", "2,3", "--frames-per-stream", "7"]))
    assert (c.concurrency, c.frames_per_stream, c.ratio_pairs) == ((2, 3), 7, QUICK.ratio_pairs)


def test_calibrate_then_normalized_rewards(tmp_path):
    from conftest import moving_square, write_tiny_checkpoint
    from dream2reward import RewardModel
    from dream2reward.data import DatasetWriter, Episode, uniform_timestamps

    ckpt = write_tiny_checkpoint(tmp_path / "m")
    w = DatasetWriter(tmp_path / "d")
    for i in range(3):
        w.add(
            Episode(f"e{i}", "push", moving_square(10, seed=i), uniform_timestamps(10, 10)),
            fps=10.0,
        )
    assert (
        main(
            [
                "calibrate",
                "--model",
                str(ckpt),
                "--data",
                str(tmp_path / "d"),
                "--max-per-task",
                "2",
            ]
        )
        == 0
    )
    cal = json.loads((ckpt / "calibration.json").read_text())["stats"]
    assert set(cal) == {"push", "*"} and cal["push"]["sigma"] > 0
    model = RewardModel.load(ckpt)
    s = model.score_episode(moving_square(10, seed=0), "push")
    mu, sigma = cal["push"]["mu"], cal["push"]["sigma"]
    assert np.allclose(s.normalized[s.valid], (s.raw[s.valid] - mu) / sigma)
    other = model.score_episode(moving_square(10, seed=0), "a task never calibrated")
    assert np.isfinite(other.normalized[other.valid]).all()  # pooled statistics


def test_calibrate_chooses_eps_num(tmp_path, capsys):
    from conftest import moving_square, write_tiny_checkpoint
    from dream2reward import RewardModel
    from dream2reward.data import DatasetWriter, Episode, uniform_timestamps

    ckpt = write_tiny_checkpoint(tmp_path / "m", meta={})  # trained before motion statistics
    w = DatasetWriter(tmp_path / "d")
    w.add(Episode("e0", "push", moving_square(10), uniform_timestamps(10, 10)), fps=10.0)
    base = ["calibrate", "--model", str(ckpt), "--data", str(tmp_path / "d")]
    # a checkpoint without motion statistics has no floor: a one-line error
    assert main([*base, "--eps-num", "floor"]) == 2
    assert "no motion statistics" in capsys.readouterr().err
    doc = json.loads((ckpt / "config.json").read_text())
    doc["meta"]["motion"] = {"percentiles": {"5": 2.5}}
    (ckpt / "config.json").write_text(json.dumps(doc))
    assert main([*base, "--eps-num", "floor"]) == 0
    assert RewardModel.load(ckpt).config.reward.eps_num == 2.5
    assert main([*base, "--eps-num", "paper"]) == 0
    assert RewardModel.load(ckpt).config.reward.eps_num == 1e-6
    assert main([*base, "--eps-num", "lots"]) == 2


def test_calibrate_sets_the_deployment_horizon_and_its_floor(tmp_path, capsys):
    from conftest import moving_square, write_tiny_checkpoint
    from dream2reward import RewardModel
    from dream2reward.data import DatasetWriter, Episode, uniform_timestamps
    from dream2reward.model.checkpoint import load_weights
    from dream2reward.serving.model_info import model_info
    from dream2reward.serving.settings import ServerSettings

    meta = {
        "motion": {"horizon": 2, "percentiles": {"5": 2.5}},
        "motion_by_offset": {"2": {"percentiles": {"5": 2.5}}, "8": {"percentiles": {"5": 6.5}}},
    }
    ckpt = write_tiny_checkpoint(tmp_path / "m", meta=meta)
    w = DatasetWriter(tmp_path / "d")
    w.add(Episode("e0", "push", moving_square(12), uniform_timestamps(12, 10)), fps=10.0)
    base = ["calibrate", "--model", str(ckpt), "--data", str(tmp_path / "d")]
    assert main([*base, "--horizon", "8"]) == 0  # ε kept, the new floor named
    assert "the motion floor at h=8 is 6.5" in capsys.readouterr().out
    assert main([*base, "--horizon", "8", "--eps-num", "floor"]) == 0
    m = RewardModel.load(ckpt)
    assert m.config.horizon == 8 and m.config.reward.eps_num == 6.5
    assert model_info(m, ServerSettings(), "t").motion_floor == 6.5
    assert main([*base, "--eps-rest", "floor"]) == 0
    m = RewardModel.load(ckpt)
    assert m.config.reward.eps_rest == 6.5
    assert model_info(m, ServerSettings(), "t").reward.eps_rest == 6.5
    assert main([*base, "--eps-rest", "off"]) == 0
    assert RewardModel.load(ckpt).config.reward.eps_rest == 0.0
    assert main([*base, "--eps-rest", "-1"]) == 2  # refused; the checkpoint is unchanged
    assert "out of range" in capsys.readouterr().err
    assert RewardModel.load(ckpt).config.reward.eps_rest == 0.0
    s = m.score_episode(moving_square(12), "push")
    assert s.valid.sum() == 12 - 8 and np.isfinite(s.normalized[s.valid]).all()
    assert main([*base, "--horizon", "3"]) == 2  # not a trained offset
    assert "must be one of K" in capsys.readouterr().err
    assert main([*base, "--horizon", "4", "--eps-num", "floor"]) == 2  # no statistics at 4
    assert "no motion statistics at h=4" in capsys.readouterr().err
    assert load_weights(ckpt).config.horizon == 4
    assert main([*base, "--ode-steps", "5"]) == 0  # fewer Euler steps, then recalibrated
    assert RewardModel.load(ckpt).config.ode_steps == 5
    assert main([*base, "--ode-steps", "0"]) == 2
    assert "ode_steps must be in 1..100" in capsys.readouterr().err
    assert load_weights(ckpt).config.ode_steps == 5


def test_data_sample_writes_stand_ins_that_the_importers_read(tmp_path, capsys):
    """`d2r data sample`: the bundled clip as a labelled dataset of six variants, a folder of
    the three successful ones as mp4, the same three as LIBERO HDF5 (upside down: `d2r data
    hdf5 --flip` gives the clip back, lossless) and one mp4, each OUT's format from its name."""
    from dream2reward.cli.sample_data import load_sample
    from dream2reward.data import Dataset
    from dream2reward.data.video import read_frames

    frames, fps, task = load_sample()
    assert frames.shape == (32, 128, 128, 3) and abs(fps - 80 / 3) < 1e-9
    for _ in range(2):  # a rerun adds nothing
        assert main(["data", "sample", str(tmp_path / "demo")]) == 0
    ds = Dataset(tmp_path / "demo")
    labels = {r.id: (r.success, r.num_frames) for r in ds}
    assert labels == {
        "forward": (True, 32),
        "reversed": (False, 32),
        "first-half": (False, 16),
        "second-half": (True, 16),
        "every-other": (True, 16),
        "still": (False, 32),
    }
    ep = ds.load(ds.records[1])
    assert ep.task == task and np.array_equal(ep.frames, frames[::-1])

    assert main(["data", "sample", str(tmp_path / "videos"), "--format", "videos"]) == 0
    videos = sorted((tmp_path / "videos").glob("*.mp4"))
    assert [read_frames(v)[0].shape[0] for v in videos] == [16, 32, 16]  # every-other, fwd, 2nd

    assert main(["data", "sample", str(tmp_path / "demos.hdf5")]) == 0
    out = tmp_path / "libero"
    assert main(["data", "hdf5", str(tmp_path / "demos.hdf5"), "--flip", "--out", str(out)]) == 0
    libero = Dataset(out)
    first = libero.load(libero.records[0])
    assert first.task == task and np.array_equal(first.frames, frames)
    said = capsys.readouterr().out
    assert main(["data", "hdf5", str(tmp_path / "demos.hdf5"), "--flip", "--out", str(out)]) == 0
    assert f"wrote 0 episodes to {out} ({len(libero)} already present)" in capsys.readouterr().out

    assert main(["data", "sample", str(tmp_path / "clip.mp4")]) == 0
    clip, _, clip_fps = read_frames(tmp_path / "clip.mp4")
    assert clip.shape == frames.shape and round(clip_fps, 2) == 26.67
    assert "wrote 6 episodes (3 successful, 3 failed)" in said + capsys.readouterr().out


def test_cluster_workdir_is_absolute_whatever_the_cwd(tmp_path, monkeypatch):
    """nginx reads the relative paths of its config from its prefix, so `d2r cluster up`'s
    default workdir (`d2r-cluster`, relative) must reach it resolved."""
    import pytest

    from dream2reward.cluster.local_cluster import LocalCluster
    from dream2reward.foundations.errors import ClusterError

    monkeypatch.chdir(tmp_path)
    try:
        cluster = LocalCluster(1, workdir="d2r-cluster")
    except ClusterError as e:  # no nginx here
        pytest.skip(str(e))
    assert cluster.workdir == tmp_path.resolve() / "d2r-cluster"
    assert cluster.proxy.workdir == cluster.workdir


def test_version_and_help_answer_without_loading_torch():
    """`d2r --version` / `--help` / another command's `--help` build no torch-backed defaults
    (issue 45: they took 4-5 s)."""
    for argv in (["--version"], ["--help"], ["score", "--help"]):
        got = subprocess.run(
            [sys.executable, "-X", "importtime", "-m", "dream2reward.cli.main", *argv],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert got.returncode == 0, got.stderr[-2000:]
        loaded = {ln.rsplit("|", 1)[-1].strip() for ln in got.stderr.splitlines() if "|" in ln}
        assert "torch" not in loaded, argv


def test_a_misspelt_flag_or_command_gets_a_suggestion(capsys):
    import pytest

    for argv, hint in (
        (["serve", "--prot", "5"], "--prot: did you mean --port?"),
        (["scroe"], "scroe: did you mean score?"),
        (["score", "--tsk", "open"], "--tsk: did you mean --task?"),
    ):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2 and hint in capsys.readouterr().err, argv


def test_a_folder_of_videos_given_as_a_dataset_names_d2r_data_folder(tmp_path, capsys):
    (tmp_path / "clip.mp4").write_bytes(b"")
    assert main(["label", "--data", str(tmp_path), "--out", str(tmp_path / "labels")]) == 2
    err = capsys.readouterr().err
    assert "make a dataset of them first" in err and f"d2r data folder {tmp_path}" in err


def test_score_notes_a_task_without_its_own_calibration(capsys, tmp_path):
    """The embedded default is calibrated per task: another wording is normalised with the
    pooled statistics, and `d2r score` says so (issue 45: it was silent)."""
    out = str(tmp_path / "r.csv")
    assert main(["score", "--task", "open the door", "--plot", "none", "--out", out]) == 0
    said = capsys.readouterr().out
    assert "'open the door' has no calibration of its own" in said and "pooled" in said
    assert main(["score", "--plot", "none", "--out", out]) == 0  # the clip's own task
    assert "no calibration of its own" not in capsys.readouterr().out
