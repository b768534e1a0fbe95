"""`d2r eval` end to end on a tiny labelled dataset: the report, its breakdowns and baselines."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import moving_square, train_tiny_baseline
from dream2reward.cli.main import main
from dream2reward.data import DatasetWriter, Episode, provenance, uniform_timestamps
from dream2reward.data.steps import Steps
from dream2reward.foundations.errors import InputError


def _steps(reward: float | None) -> Steps:
    """27 env steps under 10 frames at 10 fps (3 a frame, as Meta-World), each of `reward`
    (None: steps recorded without the env's reward, as an HDF5 demo without `rewards`)."""
    t = 27
    return Steps(
        np.zeros((t + 1, 4)),
        np.zeros((t, 4)),
        np.linspace(0.0, 0.9, t + 1),
        np.zeros(t, bool),
        np.r_[np.zeros(t - 1, bool), True],
        rewards=None if reward is None else np.full(t, reward),
    )


def _labelled(
    root, steps: bool = False, rewards: bool = True, tasks=("push the square", "pull the square")
):
    """Per task (two by default) and seed an expert (success) and a stalled square (failure),
    in both protocols, plus a post-success episode, as the Meta-World generator records them;
    with `steps`, each episode also records its env steps and the env's reward (expert 1, else
    0). Task names must differ in their first four characters (the episode ids)."""
    w = DatasetWriter(root)
    for task in tasks:
        for seed in range(2):
            for mode, speed in (("expert", 2.0), ("stall", 0.0)):
                for protocol in ("short", "fixed"):
                    f = moving_square(10, seed=seed, speed=speed)
                    ep = Episode(
                        f"{task[:4]}-{mode}-{protocol}-s{seed}",
                        task,
                        f,
                        uniform_timestamps(10, 10.0),
                        success=mode == "expert",
                        steps=_steps(float(mode == "expert") if rewards else None)
                        if steps
                        else None,
                    )
                    w.add(ep, fps=10.0, mode=mode, protocol=protocol, camera="1:64")
        f, ts = moving_square(10, speed=-2.0), uniform_timestamps(10, 10.0)
        w.add(
            Episode(
                f"{task[:4]}-undo_after-s0",
                task,
                f,
                ts,
                success=True,
                steps=_steps(0.5 if rewards else None) if steps else None,
            ),
            fps=10.0,
            mode="undo_after",
            protocol="fixed",
            camera="1:64",
        )
    return root


def test_eval_quick_with_a_baseline_writes_every_breakdown(tmp_path, tiny_ckpt):
    from dream2reward.model.reward_model import RewardModel

    data = _labelled(tmp_path / "d")
    vision = RewardModel.load(tiny_ckpt).config.vision
    demos = DatasetWriter(tmp_path / "demos")  # baselines train on positives only
    for i in range(3):
        f, ts = moving_square(10, seed=10 + i), uniform_timestamps(10, 10.0)
        demos.add(Episode(f"d{i}", "push the square", f, ts, success=True), fps=10.0)
    progress = train_tiny_baseline(
        "progress", tmp_path / "demos", tmp_path / "p", vision, tmp_path / "cache", steps=2
    )
    provenance.record(data, {"generator": "metaworld"}, 16)  # as d2r data metaworld does
    out = tmp_path / "report"
    args = ["eval", "--model", str(tiny_ckpt), "--data", str(data), "--out", str(out)]
    with pytest.raises(InputError, match="exactly one progress baseline"):
        run_eval([*args, "--quick", "--progress-weight", "0.5"])
    args += ["--quick", "--baseline", str(progress), "--set", "eps_num=0.5"]
    assert main([*args, "--progress-weight", "0.5"]) == 0
    m = json.loads((out / "metrics.json").read_text(), parse_constant=_no_nan)
    streams = np.load(out / "streams.npz")  # r^raw + 0.5·p on Dream2Reward's steps, p its own
    combined = "Dream2Reward + 0.5·progress"
    assert combined in m["methods"] and 0.0 <= m["methods"][combined]["auc"] <= 1.0
    assert set(m["hold_combined"][combined]) == set(m["hold"])  # the hold criterion, both
    assert f"| progress-regression | {combined} |" in (out / "report.md").read_text()  # tables
    for i in range(m["episodes"]):
        r, p = streams[f"Dream2Reward/{i}"], streams[f"progress-regression/{i}"]
        assert len(r) and np.array_equal(streams[f"{combined}/{i}"], r + 0.5 * p[len(p) - len(r) :])
    assert m["episodes"] == 16 and m["post_success_episodes"] == 2  # post-success never pooled
    assert m["dataset_provenance"][0]["recipe"] == {"generator": "metaworld"}  # what rendered it
    assert "Dataset rendered with metaworld" in (out / "report.md").read_text()
    assert m["inference"] == {"eps_num": 0.5}
    methods = {"Dream2Reward", "angle-only", "magnitude-only", "progress-regression"}
    assert methods <= set(m["methods"])
    assert "denoising-energy" not in m["methods"]  # --quick skips the control
    for name, method in m["methods"].items():
        assert 0.0 <= method["auc"] <= 1.0, name
    b = m["breakdown"]  # counts follow from the data written above
    assert set(b["protocol"]) == {"short", "fixed"} and set(b["family"]) >= {"stall"}
    assert {k: (v["episodes"], v["failures"]) for k, v in b["protocol"].items()} == {
        "short": (8, 4),
        "fixed": (8, 4),
    }
    assert (b["family"]["stall"]["episodes"], b["family"]["stall"]["failures"]) == (8, 8)
    assert set(b["task"]) == {"push the square", "pull the square"}
    assert m["post_success"]["undo_after"]["pairs"] == 2  # each against its seed's expert
    assert 0.0 <= m["direction"]["Dream2Reward"]["auc"] <= 1.0
    assert m["direction"]["Dream2Reward"]["episodes"] == 4  # the short-protocol experts
    assert np.isfinite(m["log_ratio"]["all"]["median_abs"])
    assert m["log_ratio"]["all"]["transitions"] == 8 * 8  # 8 experts x (10 frames - h)
    assert (out / "report.md").read_text().count("|") > 20
    report = (out / "report.md").read_text()
    for section in ("AUC by episode protocol", "AUC by failure family", "AUC by camera"):
        assert f"## {section}" in report, section
    iv = m["intervals"]  # task-bootstrap intervals: pooled and per protocol, paired differences
    assert set(iv["auc"]) == {"pooled", "short", "fixed"} and iv["unit"] == "task"
    for method, row in iv["auc"]["pooled"].items():
        assert row["value"] == pytest.approx(m["methods"][method]["auc"], abs=1e-12), method
    assert iv["auc"]["fixed"]["Dream2Reward"]["value"] == pytest.approx(
        b["protocol"]["fixed"]["Dream2Reward"], abs=1e-12
    )
    lead = iv["difference"]["pooled"][f"{combined} − progress-regression"]
    assert lead["why"] == "2 tasks, fewer than 5" and lead["low"] is None  # JSON: no interval
    assert "Dream2Reward − angle-only" in iv["difference"]["short"]
    assert "## How sure: AUC with 95% intervals (bootstrap over tasks)" in report
    assert f"| {combined} − progress-regression | " in report
    assert "(no interval: 2 tasks, fewer than 5)" in report
    assert "## AUC by task" in report and "## Direction" in report
    assert "env reward (privileged)" not in m["methods"]  # no env steps recorded
    _check_compare(out, tmp_path, iv)


def _check_compare(out, tmp_path, iv) -> None:
    """`d2r compare` of a report's two rows is the report's own paired interval, to the bit;
    reports of other episodes, rows that are not there and reports without ids are refused."""
    from dream2reward.evaluation.comparison import compare
    from dream2reward.foundations.errors import DataError

    r = compare(out, out, "Dream2Reward", "angle-only")
    for subset in ("pooled", "short", "fixed"):
        got = r["difference"][subset]["A: Dream2Reward − B: angle-only"]
        want = iv["difference"][subset]["Dream2Reward − angle-only"]
        assert (got["value"], got["why"]) == (want["value"], want["why"]), subset
    assert r["counts"] == {"pooled": (16, 8), "short": (8, 4), "fixed": (8, 4)}
    same = compare(out, out)["difference"]["pooled"]["A: Dream2Reward − B: Dream2Reward"]
    assert same["value"] == 0.0
    with pytest.raises(InputError, match=r"resamples must be 1\.\.100000"):
        compare(out, out, resamples=10**6)  # a limit: R × N weights are held at once
    with pytest.raises(InputError, match=r"has no row 'nope'; its rows are: .*angle-only"):
        compare(out, out, "Dream2Reward", "nope")
    z = dict(np.load(out / "streams.npz"))
    for name, change in (("other", "episode/id"), ("rerendered", "episode/dataset"), ("old", None)):
        (tmp_path / name).mkdir()
        other = {k: v for k, v in z.items() if k.split("/")[0] != "episode" or change}
        if change:
            other[change] = np.array([*z[change][:-1], "another"])
        np.savez(tmp_path / name / "streams.npz", **other)
    with pytest.raises(InputError, match="list the same dataset's episodes differently"):
        compare(out, tmp_path / "other")
    with pytest.raises(InputError, match=r"reports of different datasets \(index digests"):
        compare(out, tmp_path / "rerendered")
    with pytest.raises(DataError, match=r"earlier d2r eval \(no episode ids\); run `d2r eval"):
        compare(tmp_path / "old", out)
    assert main(["compare", str(out), str(out), "--method-b", "angle-only"]) == 0


def test_compare_gives_a_reports_own_paired_intervals_to_the_bit(tmp_path, tiny_ckpt):
    """On a report with enough tasks for intervals, `d2r compare` of its two rows is the
    report's paired interval: value, bounds, resamples and tasks identical."""
    from dream2reward.evaluation.comparison import compare

    tasks = [f"{verb} the square" for verb in ("push", "pull", "lift", "drop", "spin", "turn")]
    data = _labelled(tmp_path / "d", tasks=tasks)
    out = tmp_path / "report"
    assert (
        main(["eval", "--model", str(tiny_ckpt), "--data", str(data), "--out", str(out), "--quick"])
        == 0
    )
    iv = json.loads((out / "metrics.json").read_text())["intervals"]
    r = compare(out, out, "Dream2Reward", "angle-only")
    for subset in ("pooled", "short", "fixed"):
        want = iv["difference"][subset]["Dream2Reward − angle-only"]
        got = r["difference"][subset]["A: Dream2Reward − B: angle-only"]
        assert want["low"] is not None and want["tasks"] == 6, (subset, want)
        assert {k: got[k] for k in want} == want, subset


def test_eval_of_a_model_with_a_progress_head_reports_the_head_alone(tmp_path, tiny_ckpt):
    """Its Dream2Reward row is the served reward r_t + w·p_t; p_t alone is a row beside it."""
    import shutil

    from conftest import add_progress_head

    ckpt = add_progress_head(shutil.copytree(tiny_ckpt, tmp_path / "m"), 0.5)
    data, out = _labelled(tmp_path / "d"), tmp_path / "report"
    assert (
        main(["eval", "--model", str(ckpt), "--data", str(data), "--out", str(out), "--quick"]) == 0
    )
    m = json.loads((out / "metrics.json").read_text(), parse_constant=_no_nan)
    streams = np.load(out / "streams.npz")
    assert (
        "progress head" in m["methods"] and "| progress head |" in (out / "report.md").read_text()
    )
    assert "angle-only + w·progress" in m["methods"]  # the angle-only ablation of such a model
    for i in range(m["episodes"]):
        p = streams[f"progress head/{i}"]
        assert len(p) and np.all((p >= 0) & (p <= 1))


def test_eval_reports_the_env_reward_as_a_privileged_reference(tmp_path, tiny_ckpt):
    """Where every episode recorded the env's own reward, `d2r eval` reports it beside the
    model, pooled and per protocol (here it separates perfectly: expert 1, stall 0)."""
    data, out = _labelled(tmp_path / "d", steps=True), tmp_path / "report"
    args = ["eval", "--model", str(tiny_ckpt), "--data", str(data), "--out", str(out)]
    assert main([*args, "--quick"]) == 0
    m = json.loads((out / "metrics.json").read_text(), parse_constant=_no_nan)
    env = "env reward (privileged)"
    assert m["methods"][env]["auc"] == 1.0
    assert {k: v[env] for k, v in m["breakdown"]["protocol"].items()} == {
        "short": 1.0,
        "fixed": 1.0,
    }
    assert m["post_success"]["undo_after"][env]["mean_post_success"] == 0.5
    report = (out / "report.md").read_text()
    assert f"| {env} |" in report and f"angle-only | {env} |" in report  # main and breakdowns
    # one clock for both kinds of stream (the trace plot's axis): seconds from the first frame,
    # each reward at the end of its transition, env steps 1..27 and grid frames h..9 at 10 fps
    st = np.load(out / "streams.npz")
    h = json.loads((tiny_ckpt / "config.json").read_text())["config"]["horizon"]
    for i in range(m["episodes"]):
        np.testing.assert_allclose(st[f"clock/{env}/{i}"], np.linspace(0.0, 0.9, 28)[1:])
        np.testing.assert_allclose(st[f"clock/Dream2Reward/{i}"], np.arange(h, 10) / 10.0)
        assert len(st[f"clock/Dream2Reward/{i}"]) == len(st[f"Dream2Reward/{i}"])


def test_eval_of_an_unlabelled_dataset_says_how_to_label_it(tiny_ckpt, tmp_path, capsys):
    w = DatasetWriter(tmp_path / "ds")
    w.add(Episode("a", "push", moving_square(8), uniform_timestamps(8, 10)))
    ds, out = str(tmp_path / "ds"), str(tmp_path / "r")
    code = main(["eval", "--model", str(tiny_ckpt), "--data", ds, "--out", out])
    err = capsys.readouterr().err
    assert code == 2 and "no success label" in err and "--success true" in err


def run_eval(argv: list[str]) -> int:
    """`d2r eval` with its typed errors raised (main prints them as one line)."""
    from dream2reward.cli.main import build_parser

    args = build_parser().parse_args(argv)
    return args.run(args)


def _no_nan(name: str):
    raise AssertionError(f"{name} in metrics.json: strict JSON parsers reject it")


def test_eval_of_steps_without_env_rewards_has_no_reference_row(tmp_path, tiny_ckpt):
    """Steps recorded without the env's reward (an HDF5 demo without `rewards`) evaluate as
    before: no reference row, no error."""
    promised = _labelled(tmp_path / "p")  # records that name env steps their files lack
    index = promised / "episodes.jsonl"
    lines = [json.loads(x) | {"env_steps": 27} for x in index.read_text().splitlines()]
    index.write_text("".join(json.dumps(x) + "\n" for x in lines))
    for data in (_labelled(tmp_path / "d", steps=True, rewards=False), promised):
        out = tmp_path / f"report-{data.name}"
        args = ["eval", "--model", str(tiny_ckpt), "--data", str(data), "--out", str(out)]
        assert main([*args, "--quick"]) == 0
        m = json.loads((out / "metrics.json").read_text(), parse_constant=_no_nan)
        assert "env reward (privileged)" not in m["methods"] and "Dream2Reward" in m["methods"]


def test_report_names_what_made_the_dataset_render_or_import():
    from dream2reward.evaluation.report import _rendered_by

    render = {"recipe": {"generator": "metaworld"}, "versions": {"metaworld": "3.1.2"}}
    render |= {"machine": "x86_64", "simd": ["AVX2"], "gl_driver": {"version": "Mesa 22.3.6"}}
    render["gl_driver"]["renderer"] = "llvmpipe (LLVM 15.0.6, 256 bits)"
    folder = {"recipe": {"generator": "folder", "src": "/videos"}}
    folder["versions"] = {"dream2reward": "0.1.0", "opencv-python-headless": "5.1", "h5py": None}
    _, line = _rendered_by([render, render, folder])  # one phrase per distinct source
    assert line.startswith("Dataset rendered with metaworld 3.1.2") and line.count("; then ") == 1
    assert "OpenGL Mesa 22.3.6 / llvmpipe (LLVM 15.0.6, 256 bits)" in line
    assert line.endswith(
        "imported from /videos by `d2r data folder` (dream2reward 0.1.0, "
        "opencv-python-headless 5.1)."
    )
    assert _rendered_by([]) == []  # made before provenance was kept: no line


def _views(root):
    """Meta-World-like records seen from three viewpoints: corner, orbit, and held-out corner2;
    the stalled squares of corner2 move a little (so their AUC is not the others')."""
    w = DatasetWriter(root)
    kinds = ("corner", "orbit", "corner2")
    for task, env in (
        ("push the button", "button-press-v3"),
        ("pull the lever up", "lever-pull-v3"),
    ):
        for seed in range(6):
            kind = kinds[seed % 3]
            for mode, speed in (("expert", 2.0), ("stall", 0.5 if kind == "corner2" else 0.0)):
                f, ts = moving_square(10, seed=seed, speed=speed), uniform_timestamps(10, 10.0)
                ok, src = mode == "expert", f"metaworld/{env}/{mode}"
                w.add(
                    Episode(f"{env}-{mode}-s{seed}", task, f, ts, success=ok, source=src),
                    fps=10.0,
                    mode=mode,
                    protocol="short",
                    camera="1:64",
                    viewpoint_kind=kind,
                    viewpoint=kind,
                    env=env,
                )
    return root


def test_eval_reports_by_viewpoint_and_wording_and_the_research_table_reads_it(
    tmp_path, tiny_ckpt, capsys
):
    import shutil

    from conftest import add_progress_head
    from dream2reward.data.wordings import wordings
    from research.viewpoints import main as table_main

    data = _views(tmp_path / "d")
    ckpt = add_progress_head(shutil.copytree(tiny_ckpt, tmp_path / "m"), 0.5)
    base = ["eval", "--model", str(ckpt), "--data", str(data), "--quick"]
    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    m = json.loads((tmp_path / "a" / "metrics.json").read_text(), parse_constant=_no_nan)
    assert set(m["breakdown"]["viewpoint"]) == {"corner", "orbit", "corner2"}
    assert m["breakdown"]["viewpoint"]["corner2"]["episodes"] == 8
    assert set(m["direction_by_viewpoint"]) == {"corner", "orbit", "corner2"}
    assert m["trained_viewpoints"] == ["corner"]  # a checkpoint from before the record
    held = m["intervals"]["auc"]["held-out viewpoints"]["Dream2Reward"]
    assert held["value"] == pytest.approx(
        _auc_of(tmp_path / "a", data, lambda k: k != "corner"), abs=1e-12
    )
    assert "paper's reward (w=0)" in m["methods"]  # r alone beside the served r + w·p
    report = (tmp_path / "a" / "report.md").read_text()
    assert "AUC by viewpoint" in report and "| corner2 | 8 | 4 |" in report
    # the same frames under held-out wordings: every text is one of its task's held-out ones
    assert main([*base, "--out", str(tmp_path / "h"), "--instructions", "held-out"]) == 0
    h = json.loads((tmp_path / "h" / "metrics.json").read_text(), parse_constant=_no_nan)
    assert set(h["breakdown"]["wording"]) == {"held-out"}
    texts = set(h["breakdown"]["task"])
    assert texts <= set(
        wordings("button-press-v3", "held-out") + wordings("lever-pull-v3", "held-out")
    )
    capsys.readouterr()
    assert table_main([str(tmp_path / "a"), str(tmp_path / "h"), "--data", str(data)]) == 0
    out = capsys.readouterr().out
    held_row = next(r for r in out.splitlines() if r.startswith("| held out"))
    assert held_row.startswith("| held out (all but corner, orbit) | 8 | 4 |")  # corner2 only
    a_auc = _auc_of(tmp_path / "a", data, lambda k: k == "corner2")
    assert f"| {a_auc:.3f} |" in held_row


def _auc_of(report, data, keep) -> float:
    """AUC of a report's Dream2Reward episode means over the episodes whose kind `keep`s."""
    from sklearn.metrics import roc_auc_score

    from dream2reward.data import Dataset
    from dream2reward.evaluation.comparison import read_streams

    r = read_streams(report, "Dream2Reward")
    kind = {x.id: x.model_extra["viewpoint_kind"] for x in Dataset(data)}
    idx = [i for i, e in enumerate(r["id"]) if keep(kind[e])]
    return roc_auc_score(r["success"][idx], r["means"][idx])
