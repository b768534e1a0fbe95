"""Training: the rectified-flow step, kill-and-resume, positives only."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from conftest import moving_square, tiny_config, train_tiny_baseline
from dream2reward import RewardModel
from dream2reward.data import DatasetWriter, Episode, uniform_timestamps
from dream2reward.foundations.errors import DataError
from dream2reward.model.flow import euler_sample, interpolate, velocity_target
from dream2reward.training import TrainConfig, train

TINY_TRAIN = TrainConfig(
    steps=4, batch_size=8, warmup_steps=2, ckpt_every=2, val_every=2, log_every=1, val_examples=16
)


def make_dataset(root, n=4, success=None, speed=2.0):
    w = DatasetWriter(root)
    for i in range(n):
        f = moving_square(12, seed=i, speed=speed)
        w.add(
            Episode(f"ep{i}", "push the square", f, uniform_timestamps(12, 10.0), success=success),
            fps=10.0,
        )
    return root


def test_interpolation_and_target_conventions():
    eps, z1 = torch.randn(3, 2), torch.randn(3, 2)
    assert torch.equal(interpolate(eps, z1, torch.zeros(3)), eps)
    assert torch.equal(interpolate(eps, z1, torch.ones(3)), z1)
    assert torch.allclose(velocity_target(eps, z1), z1 - eps)


def test_euler_on_an_analytic_field():
    class Const(torch.nn.Module):  # v = c: exact after any number of steps
        def forward(self, x, tau, *_):
            return torch.full_like(x, 2.0)

    class Quad(torch.nn.Module):  # v = 3τ²: x_1 = x_0 + 1 in the limit
        def forward(self, x, tau, *_):
            return 3 * tau.view(-1, 1) ** 2 * torch.ones_like(x)

    x0 = torch.zeros(2, 3)
    args = (None, None, None)
    assert torch.allclose(euler_sample(Const(), x0, *args, steps=10), torch.full((2, 3), 2.0))
    left_riemann = sum(3 * (k / 10) ** 2 for k in range(10)) / 10
    assert torch.allclose(
        euler_sample(Quad(), x0, *args, steps=10), torch.full((2, 3), left_riemann)
    )


def test_train_refuses_failure_labelled_episodes(tmp_path):
    data = make_dataset(tmp_path / "d", success=False)
    with pytest.raises(DataError, match="success=false"):
        train([data], tmp_path / "run", tiny_config(), TINY_TRAIN, progress=False)


def test_train_then_resume_equals_uninterrupted(tmp_path):
    data = make_dataset(tmp_path / "d")
    cache = str(tmp_path / "cache")
    cfg = TrainConfig(**{**TINY_TRAIN.__dict__, "cache_dir": cache})
    straight = train([data], tmp_path / "a", tiny_config(), cfg, progress=False)
    half = TrainConfig(**{**cfg.__dict__, "steps": 2})
    train([data], tmp_path / "b", tiny_config(), half, progress=False)  # "killed" at step 2
    resumed = train([data], tmp_path / "b", tiny_config(), cfg, progress=False)
    a = load_file(str(tmp_path / "a" / "state" / "state.safetensors"))
    b = load_file(str(tmp_path / "b" / "state" / "state.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    model = RewardModel.load(resumed)
    assert model.meta["step"] == 4 and model.config.fps == 10.0
    s = model.score_episode(moving_square(12), "push the square")
    assert s.valid[2:].all()
    assert (
        RewardModel.load(straight).score_episode(moving_square(12), "push the square").raw[5]
        == s.raw[5]
    )
    lines = (tmp_path / "b" / "metrics.csv").read_text().splitlines()
    assert lines[0] == "step,lr,loss,val_loss" and lines[-1].startswith("4,")


def test_displacement_target_with_augmentation_trains_and_resumes(tmp_path):
    from dream2reward.model.checkpoint import load_weights, motion_floor
    from dream2reward.model.target import TargetSpace

    data = make_dataset(tmp_path / "d")
    mcfg = tiny_config(target=TargetSpace.DISPLACEMENT)
    cfg = TrainConfig(**{**TINY_TRAIN.__dict__, "history_dropout": 0.5, "camera_rates": (5.0,)})
    straight = train([data], tmp_path / "a", mcfg, cfg, progress=False)
    train([data], tmp_path / "b", mcfg, TrainConfig(**{**cfg.__dict__, "steps": 2}), progress=False)
    resumed = train([data], tmp_path / "b", mcfg, cfg, progress=False)
    a, b = load_weights(straight), load_weights(resumed)
    assert torch.equal(a.target.scale, b.target.scale)
    s = a.target.scale[:4]  # κ = 1, 2, 4, 8 (12-frame episodes have no κ = 16 transition)
    assert (s != 1).all() and (s[1:] > s[:-1]).all()  # longer offsets move further
    for k, v in a.field.state_dict().items():
        assert torch.equal(v, b.field.state_dict()[k]), k
    motion = a.meta["motion"]
    assert motion["horizon"] == mcfg.horizon and motion["transitions"] > 0
    assert 0 < motion["percentiles"]["5"] <= motion["percentiles"]["50"]
    by = a.meta["motion_by_offset"]  # every trained offset could be the deployment horizon
    assert by[str(mcfg.horizon)] == motion and set(by) == {str(k) for k in mcfg.offsets}
    floors = [motion_floor(a.meta, k) for k in mcfg.offsets[:4]]
    assert all(f > 0 for f in floors) and floors == sorted(floors)  # longer offsets move further
    assert by["16"] == {"horizon": 16, "transitions": 0} and motion_floor(a.meta, 16) is None


def test_resume_with_other_settings_is_refused(tmp_path):
    data = make_dataset(tmp_path / "d")
    cfg = TrainConfig(**{**TINY_TRAIN.__dict__, "steps": 2})
    train([data], tmp_path / "r", tiny_config(), cfg, progress=False)
    with pytest.raises(Exception, match="different settings"):
        train(
            [data],
            tmp_path / "r",
            tiny_config(),
            TrainConfig(**{**cfg.__dict__, "lr": 1.0}),
            progress=False,
        )


def test_a_run_saved_before_a_new_setting_resumes_with_its_default(tmp_path):
    """A run saved before `history_stride` existed carries no such key; resuming it reads
    the missing setting as its default, like loading an old checkpoint does."""
    import json

    data = make_dataset(tmp_path / "d")
    cfg = TrainConfig(**{**TINY_TRAIN.__dict__, "steps": 2})
    train([data], tmp_path / "r", tiny_config(), cfg, progress=False)
    state = tmp_path / "r" / "state" / "state.json"
    doc = json.loads(state.read_text())
    del doc["model"]["history_stride"]
    state.write_text(json.dumps(doc))
    model = train([data], tmp_path / "r", tiny_config(), TINY_TRAIN, progress=False)
    assert RewardModel.load(model).meta["step"] == 4
    with pytest.raises(Exception, match="different settings"):  # a real change still is refused
        train([data], tmp_path / "r", tiny_config(history_stride=2), TINY_TRAIN, progress=False)


def test_warm_start_begins_from_the_checkpoint_and_keeps_its_input_space(tmp_path):
    from dream2reward.foundations.errors import D2RError
    from dream2reward.model.checkpoint import load_weights

    base = load_weights(
        train(
            [make_dataset(tmp_path / "d")],
            tmp_path / "base",
            tiny_config(),
            TINY_TRAIN,
            progress=False,
        )
    )
    other = make_dataset(tmp_path / "other", speed=3.0)  # other demonstrations, other statistics
    still = TrainConfig(**{**TINY_TRAIN.__dict__, "lr": 0.0, "init": str(tmp_path / "base/model")})
    warm = load_weights(train([other], tmp_path / "warm", tiny_config(), still, progress=False))
    scratch = load_weights(
        train([other], tmp_path / "new", tiny_config(), TINY_TRAIN, progress=False)
    )
    for k, v in base.normalizer.state_dict().items():  # the field's input space is kept
        assert torch.equal(warm.normalizer.state_dict()[k], v), k
        assert not torch.equal(scratch.normalizer.state_dict()[k], v), k
    for k, v in base.field.state_dict().items():  # lr 0: the checkpoint's field, unchanged
        assert torch.allclose(warm.field.state_dict()[k], v, atol=1e-6), k
    assert warm.meta["init"] == str((tmp_path / "base/model").resolve())
    assert warm.meta["motion"]["transitions"] > 0  # statistics are the new data's
    with pytest.raises(D2RError, match=r"does not fit this run \(field: checkpoint"):
        train(
            [other],
            tmp_path / "bad",
            tiny_config(field=replace(tiny_config().field, width=8)),
            still,
            progress=False,
        )
    assert not (tmp_path / "bad" / "state").exists()


def test_no_language_flag(tmp_path):
    data = make_dataset(tmp_path / "d")
    cfg = TrainConfig(**{**TINY_TRAIN.__dict__, "steps": 2})
    model = RewardModel.load(
        train([data], tmp_path / "r", tiny_config(use_language=False), cfg, progress=False)
    )
    a = model.score_episode(moving_square(8), "push the square").raw
    b = model.score_episode(moving_square(8), "something else entirely").raw
    assert (a[2:] == b[2:]).all()


def test_baselines_train_and_score(tmp_path):
    from dream2reward.baselines import load_scorer
    from dream2reward.foundations.errors import InputError
    from dream2reward.model.reward_model import EpisodeInput

    data = make_dataset(tmp_path / "d")
    vision = tiny_config().vision
    for kind in ("progress", "goal"):
        path = train_tiny_baseline(kind, data, tmp_path / kind, vision, tmp_path / "cache")
        scorer = load_scorer(path)
        s = scorer.score_episodes([EpisodeInput(moving_square(12), "push the square")])[0]
        assert s.valid.all() and np.isfinite(s.raw).all()
        if kind == "progress":
            assert ((s.raw >= 0) & (s.raw <= 1)).all()
        else:
            assert (np.abs(s.raw) <= 1).all()
            with pytest.raises(InputError, match="no goal latent"):
                scorer.score_episodes([EpisodeInput(moving_square(4), "unseen task")])


def test_a_progress_baselines_network_size_and_history_are_recorded(tmp_path, capsys):
    """`d2r train-baseline --width/--depth/--history`: what is trained is what loads."""
    from dream2reward.baselines import load_scorer
    from dream2reward.cli.main import main

    data = make_dataset(tmp_path / "d")
    path = train_tiny_baseline(
        "progress",
        data,
        tmp_path / "p",
        tiny_config().vision,
        tmp_path / "cache",
        history=2,
        net={"width": 8, "depth": 1},
    )
    meta = json.loads((path / "baseline.json").read_text())
    assert meta["net"] == {"width": 8, "depth": 1} and meta["history"] == 2
    with pytest.raises(SystemExit):  # argparse: "must be a whole number >= 1"
        main(
            [
                "train-baseline",
                "--kind",
                "progress",
                "--data",
                str(data),
                "--out",
                "x",
                "--threads",
                "0",
            ]
        )
    from conftest import write_tiny_checkpoint

    like = write_tiny_checkpoint(tmp_path / "like")  # context span 6
    argv = ["train-baseline", "--kind", "progress", "--data", str(data), "--out", "x"]
    assert main([*argv, "--like", str(like), "--history", "7"]) == 2  # before any training
    assert "may read at most 6 grid latents" in capsys.readouterr().err
    scorer = load_scorer(path)
    assert scorer.history == 2 and scorer.net.inp.out_channels == 8 and len(scorer.net.blocks) == 1


def test_rewind_labels_decrease_on_the_rewound_part():
    from dream2reward.baselines.progress import rewind_batch

    rng = np.random.default_rng(0)
    idx, _, labels = rewind_batch(np.array([10]), np.array([0]), 4, 400, 1.0, rng)
    assert ((labels >= 0) & (labels <= 1)).all()
    back = [i for i in range(400) if idx[i, -1] < idx[i, -2]]  # the current frame went back
    assert back and all(labels[i] == idx[i, -1] / 9 for i in back)


def test_success_labels_reach_one_at_the_first_successful_step_and_stay_there():
    """--label success: y_t = min(1, t / t*); without ends the labels are ReWiND's t / (T - 1)."""
    from dream2reward.baselines.progress import LabelRule, rewind_batch, success_step
    from dream2reward.data.steps import Steps

    def steps(flags):  # 3 env steps a frame at 10 fps, as Meta-World's grid
        t = len(flags)
        z = np.zeros(t, bool)
        return Steps(
            np.zeros((t + 1, 1)), np.zeros((t, 1)), np.arange(t + 1) / 30, z, z, None, flags
        )

    flags = np.zeros(30, bool)
    flags[[13, 14, 20]] = True  # first success after step 13: observation 14 (t = 0.467 s)
    frames = np.arange(11) / 10  # a frame every 3 steps, from t = 0: grid steps 0..10
    assert success_step(frames, steps(flags), 10.0) == 5  # the first frame at or after it
    assert success_step(frames[:4], steps(flags), 10.0) is None  # no frame after success
    assert success_step(frames, steps(np.zeros(30, bool)), 10.0) is None
    assert success_step(frames, None, 10.0) is None
    # frames off the grid (every 3 steps at 80 Hz: 37.5 ms) on a 10 fps grid: a step's frame
    # is the one nearest it, which can come before the success; t* is a frame after it
    fast = Steps(
        np.zeros((31, 1)),
        np.zeros((30, 1)),
        np.arange(31) / 80,
        *[np.zeros(30, bool)] * 2,
        None,
        np.arange(30) >= 6,
    )  # success at observation 7: 87.5 ms
    assert (
        success_step(np.arange(10) * 0.0375, fast, 10.0) == 2
    )  # frame 5 (187.5 ms); step 1 is frame 2 (75 ms)

    lengths, starts = np.array([10, 7]), np.array([0, 10])
    args = (lengths, starts, 4, 500, 0.5)
    idx, eps, labels = rewind_batch(*args, np.random.default_rng(1), LabelRule(np.array([4, 6])))
    t = idx[:, -1] - starts[eps]
    assert np.array_equal(labels, np.minimum(1.0, t / np.array([4, 6])[eps]))
    assert (labels[(eps == 0) & (t >= 4)] == 1).all() and ((eps == 0) & (t > 4)).any()
    old = rewind_batch(*args, np.random.default_rng(1))
    same = rewind_batch(*args, np.random.default_rng(1), LabelRule(lengths - 1))
    assert all(np.array_equal(a, b) for a, b in zip(old, same, strict=True))
    assert np.array_equal(old[2], (old[0][:, -1] - starts[old[1]]) / (lengths - 1)[old[1]])


def test_done_labels_are_half_progress_and_jump_to_one_at_success():
    """--label done: y_t = min(1, t / t*) / 2 + [t >= t*] / 2, on the same draws as success."""
    from dream2reward.baselines.progress import LabelRule, rewind_batch

    lengths, starts, ends = np.array([10, 7]), np.array([0, 10]), np.array([4, 6])
    args = (lengths, starts, 4, 500, 0.5)
    idx, eps, labels = rewind_batch(*args, np.random.default_rng(1), LabelRule(ends, done=True))
    t, end = idx[:, -1] - starts[eps], ends[eps]
    assert np.array_equal(labels, np.minimum(1.0, t / end) / 2 + (t >= end) / 2)
    assert labels[t < end].max() < 0.5 and (labels[t >= end] == 1).all()
    # the same sequences drawn
    same = rewind_batch(*args, np.random.default_rng(1), LabelRule(ends))
    assert np.array_equal(idx, same[0]) and np.array_equal(eps, same[1])
    rewound = (idx[:, -1] < idx[:, -2]) & (t < end)  # undoing progress lowers the label
    assert rewound.any() and (labels[rewound] == t[rewound] / end[rewound] / 2).all()


def test_rewind_cost_makes_undoing_cost_more_than_it_undid():
    """--rewind-cost c: a rewound frame s after split k is labelled max(0, y_k - c (y_k - y_s));
    forward frames and the draws are unchanged, and c = 1 is ReWiND's label bit for bit."""
    from dream2reward.baselines.progress import LabelRule, rewind_batch

    # clips of 6 frames and a history of 12: every window holds its whole sequence, so the
    # split point k is the window's peak and a frame is rewound iff it is below that peak
    lengths, starts, ends = np.array([6, 6]), np.array([0, 6]), np.array([3, 5])
    args = (lengths, starts, 12, 800, 1.0)
    old = rewind_batch(*args, np.random.default_rng(3), LabelRule(ends))
    same = rewind_batch(*args, np.random.default_rng(3), LabelRule(ends, rewind_cost=1.0))
    new = rewind_batch(*args, np.random.default_rng(3), LabelRule(ends, rewind_cost=2.0))
    assert all(np.array_equal(a, b) for a, b in zip(old, same, strict=True))
    assert np.array_equal(old[0], new[0]) and np.array_equal(old[1], new[1])
    idx, eps = old[0], old[1]
    t, k, end = idx[:, -1] - starts[eps], idx.max(1) - starts[eps], ends[eps]
    back = t < k
    y_s, y_k = np.minimum(1.0, t / end), np.minimum(1.0, k / end)
    assert back.any() and np.array_equal(old[2], y_s)
    assert np.array_equal(new[2][~back], y_s[~back])
    assert np.allclose(new[2][back], np.maximum(0.0, y_k - 2 * (y_k - y_s))[back])
    assert (new[2][back] < old[2][back]).any() and (new[2] == 0).any()  # the floor is reached
    held = back & (t >= end)  # rewinding within the held tail costs nothing
    assert held.any() and (new[2][held] == 1).all()


def test_train_baseline_label_success_reads_the_recorded_success_flags(tmp_path, capsys):
    from dream2reward.cli.main import main
    from dream2reward.data.steps import Steps

    w = DatasetWriter(tmp_path / "d")
    for i in range(3):
        t, z = 33, np.zeros(33, bool)  # 12 frames at 10 fps, 3 env steps a frame
        flags = np.arange(t) >= 10 + i
        rec = Steps(
            np.zeros((t + 1, 1)), np.zeros((t, 1)), np.arange(t + 1) / 30, z, z, None, flags
        )
        f = moving_square(12, seed=i)
        w.add(Episode(f"ep{i}", "push the square", f, uniform_timestamps(12, 10.0), steps=rec))
    make_dataset(tmp_path / "plain", n=1)
    path = train_tiny_baseline(
        "progress",
        tmp_path / "d",
        tmp_path / "p",
        tiny_config().vision,
        tmp_path / "c",
        label="success",
    )
    meta = json.loads((path / "baseline.json").read_text())
    assert meta["label"] == "success" and meta["label_fallback_episodes"] == 0
    from dream2reward.baselines.training import _success_ends
    from dream2reward.data.dataset import Dataset

    ds = Dataset(tmp_path / "d")  # first successes after steps 10, 11, 12: observations 11-13
    ends, fallback = _success_ends([(ds, r) for r in ds], [np.zeros(12)] * 3, 10.0)
    assert ends.tolist() == [4, 4, 5] and fallback == 0  # the frames at or after them
    argv = ["train-baseline", "--kind", "progress", "--steps", "2", "--fps", "10", "--label"]
    out = ["--out", str(tmp_path / "q"), "--cache-dir", str(tmp_path / "c")]
    assert main([*argv, "success", "--data", str(tmp_path / "plain"), *out]) == 0
    assert "1 of 1 demonstrations recorded no success flag" in capsys.readouterr().out
    assert json.loads((tmp_path / "q" / "baseline.json").read_text())["label"] == "success"
    assert main([*argv, "done", "--data", str(tmp_path / "plain"), *out]) == 0
    meta = json.loads((tmp_path / "q" / "baseline.json").read_text())
    assert meta["label"] == "done" and meta["label_fallback_episodes"] == 1
    assert meta["rewind_cost"] == 1.0
    assert "1 of 1 demonstrations recorded no success flag" in capsys.readouterr().out
    for bad in ("11", "nan", "-1"):
        cost = ["--rewind-cost", bad, "--data", str(tmp_path / "plain")]
        assert main([*argv, "done", *cost, *out]) == 2
        assert "rewind cost" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*argv, "frames", "--data", str(tmp_path / "plain"), *out])
    goal = [
        "train-baseline",
        "--kind",
        "goal",
        "--label",
        "success",
        "--data",
        str(tmp_path / "plain"),
    ]
    assert main([*goal, *out]) == 2
    assert (
        "--label, --rewind-cost and --mismatch-* choose a progress baseline's labels"
        in capsys.readouterr().err
    )


def test_train_cli_init_takes_the_checkpoints_settings(tmp_path, capsys):
    from dream2reward.cli.main import main
    from dream2reward.model.checkpoint import load_weights

    data = make_dataset(tmp_path / "d")
    base = train([data], tmp_path / "base", tiny_config(), TINY_TRAIN, progress=False)
    run = ["train", "--init", str(base), "--data", str(data), "--steps", "2", "--ckpt-every", "2"]
    assert main([*run, "--out", str(tmp_path / "ft"), "--val-every", "2"]) == 0
    ft = load_weights(tmp_path / "ft" / "model")
    assert ft.config == load_weights(base).config  # 10 fps, width 16: not the CLI's defaults
    assert ft.meta["step"] == 2 and ft.meta["init"] == str(base.resolve())
    from conftest import add_progress_head
    from dream2reward import RewardModel

    add_progress_head(base, 0.5)  # fine-tuning a model with a progress head (the default)
    assert main([*run, "--out", str(tmp_path / "ft-head"), "--val-every", "2"]) == 0
    head = RewardModel.load(tmp_path / "ft-head" / "model")  # the head came along
    assert head.config.progress_weight == 0.5 and head.engine.progress_history == 4
    capsys.readouterr()
    assert main([*run, "--out", str(tmp_path / "bad"), "--width", "64"]) == 2
    err = capsys.readouterr().err
    assert "--width: with --init the model settings are the checkpoint's" in err
    assert not (tmp_path / "bad").exists()


def test_train_cli_refuses_a_history_stride_out_of_range(tmp_path, capsys):
    from dream2reward.cli.main import main

    data = make_dataset(tmp_path / "d")
    run = ["train", "--data", str(data), "--out", str(tmp_path / "o"), "--history-stride"]
    with pytest.raises(SystemExit) as e:
        main([*run, "0"])
    assert e.value.code == 2 and "whole number >= 1" in capsys.readouterr().err
    assert main([*run, "81"]) == 2  # (4-1)·81 + 16 + 1 grid steps of context
    err = capsys.readouterr().err
    assert "at most 256" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_instruction_mismatch_pairs_clips_with_other_tasks_at_label_zero():
    """Mismatch(p, near): a share p of the draws get another task's instruction and label 0,
    from the `near` tasks whose first latents are closest (all others when 0); p = 0 returns
    the draws untouched (the training's bitwise equality with the code before mismatch was
    checked once by hand, against a tiny run of the earlier commit); limits are refused."""
    from dream2reward.baselines.progress import Mismatch
    from dream2reward.foundations.errors import D2RError

    first = np.array([[0.0], [1.0], [5.0], [1.5]])  # task 1's nearest: 3, then 0, then 2
    assert [o.tolist() for o in Mismatch(0.5, near=1).others(first)] == [[1], [3], [3], [1]]
    assert Mismatch(0.5, near=2).others(first)[1].tolist() == [3, 0]
    assert [o.tolist() for o in Mismatch(0.5).others(first)][2] == [0, 1, 3]
    tasks, labels = np.repeat(np.arange(4), 500), np.linspace(0, 1, 2000)
    same = Mismatch().apply(tasks, labels, Mismatch().others(first), np.random.default_rng(0))
    assert same[0] is tasks and same[1] is labels
    said, y = Mismatch(0.3).apply(tasks, labels, Mismatch().others(first), np.random.default_rng(0))
    hit = said != tasks
    assert 0.25 < hit.mean() < 0.35 and (y[hit] == 0).all()
    assert np.array_equal(y[~hit], labels[~hit])
    near = Mismatch(0.9, near=1)
    said, _ = near.apply(tasks, labels, near.others(first), np.random.default_rng(1))
    hit = said != tasks
    assert 0.85 < hit.mean() < 0.95  # each to its nearest task
    assert np.array_equal(said[hit], np.array([1, 3, 3, 1])[tasks[hit]])
    for bad in ({"p": 0.95}, {"p": float("nan")}, {"p": 0.2, "near": -1}, {"near": 2}):
        with pytest.raises(D2RError, match="instruction mismatch"):
            Mismatch(**bad)
    Mismatch(0.2, near=3).check(4)
    for tasks_, match in ((4, "hold 4 tasks; give 1..3"), (1, "at least two tasks")):
        with pytest.raises(D2RError, match=match):
            Mismatch(0.2, near=4).check(tasks_)


def test_train_baseline_with_instruction_mismatch_records_it(tmp_path, capsys):
    from dream2reward.cli.main import main

    w = DatasetWriter(tmp_path / "d")
    for i in range(4):
        task = ("push the square", "lift the square")[i % 2]
        w.add(Episode(f"ep{i}", task, moving_square(12, seed=i), uniform_timestamps(12, 10.0)))
    argv = ["train-baseline", "--kind", "progress", "--steps", "3", "--fps", "10"]
    out = ["--out", str(tmp_path / "p"), "--cache-dir", str(tmp_path / "c")]
    mis = ["--mismatch-p", "0.25", "--mismatch-near", "1"]
    assert main([*argv, *mis, "--data", str(tmp_path / "d"), *out]) == 0
    meta = json.loads((tmp_path / "p" / "baseline.json").read_text())
    assert meta["mismatch"] == {"p": 0.25, "near": 1}
    capsys.readouterr()
    bads = (["--mismatch-p", "0.95"], ["--mismatch-p", "nan"], ["--mismatch-near", "-1"])
    for bad in (*bads, ["--mismatch-near", "1"], [*mis[:2], "--mismatch-near", "2"]):
        assert main([*argv, *bad, "--data", str(tmp_path / "d"), *out]) == 2
        assert "instruction mismatch" in capsys.readouterr().err
    one = make_dataset(tmp_path / "one", n=2)  # a single task: no other instruction to pair
    assert main([*argv, *mis, "--data", str(one), *out]) == 2
    assert "at least two tasks" in capsys.readouterr().err


def test_adapt_fine_tunes_replaces_the_heads_calibrates_and_compares(tmp_path, capsys):
    from conftest import add_progress_head
    from dream2reward import RewardModel
    from dream2reward.cli.main import main

    data = make_dataset(tmp_path / "d", success=True)
    base = train([data], tmp_path / "base", tiny_config(), TINY_TRAIN, progress=False)
    add_progress_head(base, 0.5)  # the old camera's head: never kept
    w = DatasetWriter(tmp_path / "val")  # the user's rollouts: moving succeeded, still failed
    for i in range(4):
        f = moving_square(12, seed=10 + i, speed=2.0 if i % 2 else 0.0)
        ep = Episode(
            f"v{i}", "push the square", f, uniform_timestamps(12, 10.0), success=i % 2 == 1
        )
        w.add(ep, fps=10.0)
    run = ["adapt", "--model", str(base), "--data", str(data), "--steps", "2"]
    assert (
        main(
            [
                *run,
                "--out",
                str(tmp_path / "a"),
                "--head-steps",
                "2",
                "--val",
                str(tmp_path / "val"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "fine-tune the field:" in out and "CPU min in all" in out
    assert "served AUC" in out and "  before " in out and "   after " in out
    m = RewardModel.load(tmp_path / "a" / "model")
    assert m.config.progress_weight == 1.0 and m.engine.progress_history > 0
    assert m.engine.calibration.stats and m.meta["init"] == str(base.resolve())
    from dream2reward.data.dataset import Dataset

    fitted = m.engine.familiarity is not None  # on the user's own demos, from 10 of them
    assert fitted == (len(Dataset(data)) >= 10) and fitted == ("fit familiarity:" in out)
    assert main([*run, "--out", str(tmp_path / "b"), "--heads", "drop"]) == 0
    dropped = RewardModel.load(tmp_path / "b" / "model")
    assert dropped.config.progress_weight == 0 and dropped.engine.progress_history == 0
    failures = make_dataset(tmp_path / "f", success=False)
    capsys.readouterr()
    bad = ["adapt", "--model", str(base), "--data", str(failures), "--out", str(tmp_path / "c")]
    assert main(bad) == 2
    assert "successful demonstrations only" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def test_adapt_s_ema_follows_a_short_fine_tune():
    """The served field is the EMA: at training's 0.999, 600 steps would keep 55 % of the start's
    weights. adapt's default window is a tenth of the run (the start forgotten by its end)."""
    from dream2reward.cli.adapt import ema_decay

    assert ema_decay(600) == pytest.approx(1 - 1 / 60) and 0.999**600 > 0.5
    assert ema_decay(600) ** 600 < 1e-4 and ema_decay(100_000) == 0.999
    assert 0 < ema_decay(2) < 1  # tiny test runs stay a moving average


def test_adapt_refuses_an_ema_decay_or_calibration_count_out_of_range(tmp_path, capsys):
    from dream2reward.cli.main import main

    out = ["adapt", "--data", str(tmp_path / "d"), "--out", str(tmp_path / "a")]
    for bad, says in ((["--ema-decay", "1.5"], "in (0, 1)"), (["--calibrate-per-task", "0"], "1")):
        assert main([*out, *bad]) == 2
        assert says in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
