"""Familiarity φ_t (issue 46): its definition, its calibration, and the same numbers offline,
streamed, over the wire and in the metrics."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from conftest import moving_square, running_server, same, scrape
from dream2reward import EpisodeInput, RewardModel
from dream2reward.data.dataset import DatasetWriter
from dream2reward.data.episode import Episode
from dream2reward.model.familiarity import FLAG_QUANTILE, Familiarity, cdf, episode_familiarity
from dream2reward_client import Episode as ClientEpisode
from dream2reward_client import RewardClient


def gaussian_episodes(n: int, shift: float = 0.0, seed: int = 0) -> list[torch.Tensor]:
    base = torch.randn(1, 8, 4, 4, generator=torch.Generator().manual_seed(99))  # the scene
    g = torch.Generator().manual_seed(seed)
    return [base + shift + 0.3 * torch.randn(20, 8, 4, 4, generator=g) for _ in range(n)]


def test_phi_is_the_share_of_held_out_reference_frames_less_typical():
    fam = Familiarity.fit(gaussian_episodes(60))
    phi = torch.cat([fam(z) for z in gaussian_episodes(40, seed=1)])
    assert bool(((phi >= 0) & (phi <= 1)).all())
    assert 0.3 < float(phi.median()) < 0.7  # like the held-out frames: about uniform
    assert float(fam(gaussian_episodes(3, shift=2.0, seed=2)[0]).max()) == 0.0  # moved camera
    # the threshold flags about FLAG_QUANTILE % of episodes like the training ones, and every
    # episode from elsewhere
    fresh = [fam.unfamiliar(fam(z).numpy()) for z in gaussian_episodes(200, seed=3)]
    assert np.mean(fresh) < 4 * FLAG_QUANTILE / 100  # 12 held-out episodes set it: noisy
    assert all(fam.unfamiliar(fam(z).numpy()) for z in gaussian_episodes(20, 2.0, seed=4))


def test_cdf_is_linear_between_stored_quantiles_and_clipped_outside():
    q = torch.tensor([1.0, 2.0, 4.0], dtype=torch.float64)
    d = torch.tensor([0.5, 1.0, 1.5, 3.0, 4.0, 9.0], dtype=torch.float64)
    assert cdf(d, q).tolist() == [0.0, 0.0, 0.25, 0.75, 1.0, 1.0]


def test_a_frame_phi_does_not_depend_on_its_batch_and_survives_save(tmp_path):
    fam = Familiarity.fit(gaussian_episodes(20))
    z = gaussian_episodes(1, seed=5)[0].repeat(4, 1, 1, 1)[:67]
    alone = torch.cat([fam(z[i : i + 1]) for i in range(len(z))])
    assert torch.equal(fam(z), alone)
    fam.save(tmp_path)
    back = Familiarity.load(tmp_path)
    assert torch.equal(back(z), fam(z)) and back.threshold == fam.threshold
    assert torch.equal(back.held_out, fam.held_out) and len(fam.held_out) == 4  # 20 / 5
    assert Familiarity.load(tmp_path / "none") is None


def test_the_threshold_is_the_chosen_percentile_of_the_held_out_episodes():
    episodes = gaussian_episodes(60)
    five, one = Familiarity.fit(episodes, flag_percent=5.0), Familiarity.fit(episodes, 1.0)
    assert torch.equal(five.held_out, one.held_out)  # the same fit, another percentile
    held = five.held_out.numpy()
    assert list(held) == sorted(held) and five.threshold == float(np.percentile(held, 5.0))
    assert one.threshold == float(np.percentile(held, 1.0)) <= five.threshold
    # an episode's familiarity is the 90th percentile of its frames' φ_t, NaN left out
    assert episode_familiarity(np.array([0.0] * 9 + [1.0, np.nan])) == pytest.approx(0.1)
    assert np.isnan(episode_familiarity(np.array([np.nan])))

    with pytest.raises(ValueError, match="flag_percent"):
        Familiarity.fit(episodes, flag_percent=60)


def test_too_few_demonstrations_are_refused():
    with pytest.raises(ValueError, match="at least 10"):
        Familiarity.fit(gaussian_episodes(4))


@pytest.fixture(scope="module")
def familiar_model(tiny_ckpt, tmp_path_factory):
    """The tiny model with a familiarity fitted by `d2r familiarity` on moving squares."""
    from dream2reward.cli.main import main

    root = tmp_path_factory.mktemp("fam")
    ckpt = root / "ckpt"
    shutil.copytree(tiny_ckpt, ckpt)
    w = DatasetWriter(root / "demos")
    for seed in range(12):
        frames = moving_square(12, seed=seed)
        w.add(Episode(f"e{seed}", "push", frames, np.arange(len(frames)) / 10.0, success=True))
    assert main(["familiarity", "--model", str(ckpt), "--data", str(root / "demos")]) == 0
    return RewardModel.load(ckpt)


def test_familiarity_offline_streamed_and_over_the_wire_are_bitwise_the_same(familiar_model):
    clip = moving_square(12, seed=40)
    noise = np.random.default_rng(0).integers(0, 255, clip.shape, dtype=np.uint8)
    off = familiar_model.score_episodes([EpisodeInput(clip, "push"), EpisodeInput(noise, "push")])
    fam = familiar_model.engine.familiarity
    assert np.isfinite(off[0].familiarity[off[0].valid]).all()
    assert not fam.unfamiliar(off[0].familiarity) and fam.unfamiliar(off[1].familiarity)
    with running_server(familiar_model) as srv:
        client = RewardClient(f"localhost:{srv.port}")
        info = client.info()
        assert info.familiarity_threshold == fam.threshold
        for frames, s in ((clip, off[0]), (noise, off[1])):
            with client.stream(ClientEpisode(task="push")) as st:
                got = [st.score(f) for f in frames]
            streamed = [r.familiarity for r in got]
            assert same(streamed, s.familiarity)
            result = client.score_episode(frames, "push")
            assert same([r.familiarity for r in result.results], s.familiarity)
            assert result.familiarity == pytest.approx(s.episode_familiarity)
            assert info.unfamiliar(result.familiarity) == (frames is noise)
        unfamiliar = scrape(srv.metrics_port)[
            "d2r_unfamiliar_frames_total", frozenset({("task", srv.metrics.task_label("push"))})
        ]
        below = sum(int((s.familiarity < fam.threshold).sum()) for s in off)
        assert unfamiliar == 2 * below > 0  # streamed once and scored as an episode once
        client.close()


def test_without_a_fitted_familiarity_phi_is_nan(tiny_model):
    s = tiny_model.score_episodes([EpisodeInput(moving_square(12), "push")])[0]
    assert np.isnan(s.familiarity).all() and np.isnan(s.episode_familiarity)


def test_d2r_score_and_label_warn_about_unfamiliar_episodes_with_the_remedy(
    familiar_model, tmp_path, capsys
):
    from dream2reward.cli.main import main

    ckpt = str(familiar_model.path)
    noise = np.random.default_rng(1).integers(0, 255, (12, 64, 64, 3), dtype=np.uint8)
    clips = {"square": moving_square(12, seed=40), "noise": noise}  # as above
    w = DatasetWriter(tmp_path / "rollouts")
    for name, frames in clips.items():
        np.savez(tmp_path / f"{name}.npz", frames=frames, timestamps=np.arange(12) / 10.0)
        w.add(Episode(name, "push", frames, np.arange(12) / 10.0))
    for name in clips:
        out = str(tmp_path / f"{name}.csv")
        args = ["score", str(tmp_path / f"{name}.npz"), "--task", "push", "--model", ckpt]
        assert main([*args, "--out", out, "--plot", "none"]) == 0
        said = capsys.readouterr().out
        assert ("unlike the model's training frames" in said) == (name == "noise")
        assert "d2r adapt" in said or name != "noise"
    out = tmp_path / "labels"
    args = ["label", "--model", ckpt, "--data", str(tmp_path / "rollouts"), "--out", str(out)]
    assert main(args) == 0
    said = capsys.readouterr().err  # beside the progress bar, not in the run's output
    assert "warning: 1 of 2 episodes are unlike the model's training frames" in said
    assert "e.g. noise:" in said and "d2r adapt" in said
    index = {r["id"]: r for r in map(json.loads, (out / "index.jsonl").read_text().splitlines())}
    assert index["noise"]["unfamiliar"] and not index["square"]["unfamiliar"]
    assert 0 <= index["noise"]["familiarity"] < familiar_model.engine.familiarity.threshold


def test_d2r_info_states_the_familiarity_threshold(familiar_model, tiny_ckpt, capsys):
    from dream2reward.cli.main import main

    thr = familiar_model.engine.familiarity.threshold
    assert main(["info", "--model", str(familiar_model.path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["familiarity_threshold"] == thr
    assert main(["info", "--model", str(familiar_model.path)]) == 0
    assert f"is below {thr:.3f}" in capsys.readouterr().out
    assert main(["info", "--model", str(tiny_ckpt)]) == 0
    assert "familiarity  not fitted" in capsys.readouterr().out
    with running_server(familiar_model) as srv:
        assert main(["info", "--address", f"localhost:{srv.port}", "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["familiarity_threshold"] == thr


def test_model_cost_states_what_familiarity_costs_a_frame(familiar_model, capsys):
    from dream2reward.benchmarks.model_cost import main

    assert main([str(familiar_model.path), "--frames", "8", "--rounds", "1"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])[str(familiar_model.path)]
    assert out["familiarity_ms_per_frame"] > 0
    assert 0 < out["familiarity_share"] < 1  # a part of the frame's encoder + field + readout


def test_the_research_flag_table_counts_each_row_and_the_unions():
    from research.familiarity import flag_table

    rows = [
        {"kind": "corner", "failure": False, "familiarity": 0.5},
        {"kind": "corner", "failure": False, "familiarity": 0.01},
        {"kind": "corner", "failure": True, "familiarity": 0.4},
        {"kind": "corner3", "failure": False, "familiarity": 0.0},
        {"kind": "orbit-far", "failure": False, "familiarity": 0.2},
    ]
    t = flag_table(rows, 0.1, ["corner"])
    assert t["corner expert"] == {"episodes": 2, "flagged": 0.5}
    assert t["corner failure"] == {"episodes": 1, "flagged": 0.0}
    assert t["trained expert"] == {"episodes": 2, "flagged": 0.5}
    assert t["held out expert"] == {"episodes": 2, "flagged": 0.5}
    assert t["corner3 expert"]["flagged"] == 1.0 and t["orbit-far expert"]["flagged"] == 0.0


def test_the_default_model_ships_a_familiarity_and_the_sample_clip_is_familiar():
    """The embedded default carries the familiarity of docs/research/familiarity (fitted on
    197 corner demonstrations); its own held-out sample clip is not flagged, and the file is
    not part of the checkpoint's identity (model_version unchanged)."""
    from dream2reward.model.checkpoint import digest
    from dream2reward.model.reward_model import default_model_path

    model = RewardModel.load()
    fam = model.engine.familiarity
    assert fam is not None and fam.reference_episodes == 197 and len(fam.held_out) == 40
    assert fam.threshold == pytest.approx(0.2209, abs=1e-4)
    frames = np.load(default_model_path().parent / "sample_clip.npz")["frames"]
    s = model.score_episode(frames, "open the door with a revolving joint", fps=80 / 3)
    assert not fam.unfamiliar(s.familiarity) and s.episode_familiarity > fam.threshold
    assert digest(default_model_path()) == "75107bc177ab"
