"""`d2r bench` end to end on the tiny model (a smoke run: ratios exist, files are written)."""

from __future__ import annotations

import json

import pytest

from dream2reward.benchmarks.bench import BenchConfig, run_bench


def test_bench_smoke(tiny_ckpt, tmp_path):
    cfg = BenchConfig(
        concurrency=(1, 2),
        frames_per_stream=5,
        frame_size=64,
        compare_at=2,
        max_batch_size=4,
        ratio_pairs=1,
        paced_frames=6,
        paced_runs=2,
    )
    r = run_bench(tiny_ckpt, tmp_path, cfg, progress=False)
    assert r["encoder_pass_ms"] > 0
    for kind in ("server", "in_process"):
        for c in (1, 2):
            assert r[kind][c]["frames"] == 5 * c and r[kind][c]["p99_ms"] >= r[kind][c]["p50_ms"]
    assert r["server"][2]["errors"] == 0 and r["server_paced"]["frames"] == 6
    assert r["in_process"][2]["errors"] == 0
    assert {"encode", "field", "readout", "queue", "decode"} <= set(r["server"][2]["stage_mean_ms"])
    assert all(v > 0 for v in r["ratios"].values())
    assert len(r["ratio_pair_samples"]) == 1 and len(r["encoder_pass_samples_ms"]) == 3
    assert len(r["paced_run_samples"]) == 2 and r["server_paced"] in r["paced_run_samples"]
    echo, budget = r["grpc_echo"], r["paced_latency_budget_ms"]
    assert echo["p50_ms"] > 0 and echo["paced_p50_ms"] > 0
    assert budget["p50"] == r["server_paced"]["p50_ms"]
    assert budget["encode_stage"] == r["server_paced"]["stage_mean_ms"]["encode"]
    assert budget["grpc_floor"] == echo["paced_p50_ms"]
    assert budget["encode_stage"] + budget["grpc_floor"] + budget["rest"] == pytest.approx(
        budget["p50"]
    )
    saved = json.loads((tmp_path / "bench.json").read_text())
    assert saved["ratios"] == r["ratios"]
    m = saved["machine"]  # which machine, and how busy: absolute figures compare only on one
    assert m["cpu"] and m["cores"] >= 1 and m["torch_threads"] >= 1 and isinstance(m["simd"], list)
    assert len(m["load_before"]) == len(m["load_after"]) == 3
    assert (tmp_path / "bench.png").read_bytes()[:4] == b"\x89PNG"


def test_model_cost_reports_both_networks(tiny_ckpt, tmp_path, capsys):
    import json

    from conftest import add_progress_head, write_tiny_checkpoint
    from dream2reward.benchmarks.model_cost import main

    # and a head reading more latents (6) than the field's history (4), padded as served
    longer = add_progress_head(write_tiny_checkpoint(tmp_path / "long"), 0.5, reads=6)
    for ckpt in (tiny_ckpt, longer):
        assert main([str(ckpt), "--frames", "6", "--rounds", "1"]) == 0
        out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        cost = out[str(ckpt)]
        assert cost["encoder_ms_per_frame"] > 0 and cost["field_ms_per_prediction"] > 0
        assert cost["readout_ms_per_frame"] > 0
        assert cost["familiarity_ms_per_frame"] == 0 == cost["familiarity_share"]  # none fitted
