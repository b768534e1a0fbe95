"""The evaluation report: report.md (tables), metrics.json (every number), PNG figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dream2reward.evaluation.breakdown import ENV_REWARD
from dream2reward.evaluation.interval import interval_tables
from dream2reward.foundations import strict_json
from dream2reward.model.reward import ema_smooth

PAPER = {
    "auc": 0.95,
    "gap": 0.376,
    "flat_fraction": 0.024,
    "coverage": 0.942,
    "low_quality_negative_fraction": 0.745,
    "reward_time_mi": 0.011,
    "effective_credit_fraction": 0.801,
    "failure_drop_min_auc": 0.661,
    "end_segment_gap": 0.098,
    "failed_end_segment_reward": -0.091,
}
COLUMNS = [
    (
        "auc",
        "AUC ↑",
        "failure detection from each episode's mean reward (ROC-AUC), all tasks pooled",
    ),
    ("macro_auc", "macro AUC ↑", "the same AUC within each task, averaged over tasks"),
    ("gap", "gap ↑", "mean reward of successful minus failed episodes, min–max scaled to [0, 1]"),
    ("flat_fraction", "flat ↓", "steps whose reward moves ≤ 0.02 MAD from the step before"),
    ("coverage", "coverage ↑", "steps more than 0.5 MAD from their episode's median"),
    ("low_quality_negative_fraction", "low-q neg ↑", "steps of failed episodes below zero"),
    (
        "reward_time_mi",
        "I(R;T) ↓",
        "mutual information of reward and elapsed time (nats, "
        "shuffle-corrected): high means the reward is a clock",
    ),
]
CREDIT = [
    (
        "effective_credit_fraction",
        "eff. credit ↑",
        "steps more than 0.5 × their episode's own "
        "MAD from its median: the steps that carry credit",
    ),
    (
        "failure_drop_min_auc",
        "fail-drop min-AUC ↑",
        "per task, among steps below the task's "
        "median: AUC of failed vs successful steps; the worst task",
    ),
    ("end_segment_gap", "end gap ↑", "last 20 % of an episode: successful minus failed mean"),
    ("failed_end_segment_reward", "failed end ↓", "last 20 % of failed episodes: mean reward"),
]


def _table(results: dict, cols) -> list[str]:
    lines = ["| method | " + " | ".join(c for _, c, _ in cols) + " |"]
    lines.append("|---" * (len(cols) + 1) + "|")
    for name, m in results["methods"].items():
        lines.append(f"| {name} | " + " | ".join(f"{m[k]:.3f}" for k, _, _ in cols) + " |")
    paper = [f"{PAPER[k]:.3f}" if k in PAPER else "–" for k, _, _ in cols]
    lines.append("| *paper (D2R)* | " + " | ".join(paper) + " |")
    # every column in one line (MAD: per-task median absolute deviation of the reward)
    lines += ["", *(f"- **{c}**: {d}." for _, c, d in cols)]
    return lines


def write_report(
    out: Path,
    results: dict,
    streams: dict,
    clocks: dict,
    success: np.ndarray,
    comp: dict,
    wrong: dict,
    log_ratio: dict | None = None,
    episodes: dict[str, list[str]] | None = None,
) -> None:
    (out / "metrics.json").write_text(strict_json.dumps(results, indent=1))
    # every method's per-episode valid streams and their clocks (seconds from the episode's
    # first frame), and each episode's id / task / protocol, to recompute or compare later
    np.savez_compressed(
        out / "streams.npz",
        success=success,
        **{f"episode/{k}": np.array(v, dtype=str) for k, v in (episodes or {}).items()},
        **{f"{name}/{i}": s for name, st in streams.items() for i, s in enumerate(st)},
        **{f"clock/{name}/{i}": t for name in streams for i, t in enumerate(clocks[name])},
    )
    figs = [_roc(out, streams, success), _traces(out, streams, clocks, results["examples"])]
    if "mechanism" in results:
        figs.append(_boxes(out, comp, wrong, success))
    if log_ratio and any(log_ratio.values()):
        figs.append(_log_ratio_hist(out, log_ratio))
    md = [
        f"# Evaluation: {results['dataset']}",
        "",
        f"{results['episodes']} episodes ({results['successes']} successful, "
        f"{results['failures']} failed) over {results['tasks']} tasks. AUC: failure detection "
        "from the episode-mean native reward (pooled; macro over tasks); gap: success − "
        "failure after per-method min–max to [0, 1]; per-step statistics on per-task "
        "median/MAD-normalised streams, macro over tasks.",
        *_rendered_by(results.get("dataset_provenance", [])),
        *(
            [
                "",
                f"*{ENV_REWARD}* is the reward the environment recorded with each step "
                "(Meta-World: its hand-shaped dense reward, computed from the true object and "
                "goal positions; robomimic and LIBERO files: their sparse success reward): a "
                "reference for how a reward with privileged information separates these "
                "episodes, not a method that sees only frames.",
            ]
            if ENV_REWARD in results["methods"]
            else []
        ),
        "",
        "## Failure separation and signal quality",
        "",
        *_table(results, COLUMNS),
        "",
        *(interval_tables(results["intervals"]) if "intervals" in results else []),
        "## Transition-label statistics",
        "",
        *_table(results, CREDIT),
        "",
        *breakdown_tables(results),
    ]
    if "mechanism" in results:
        md += _mechanism_table(results["mechanism"])
    md += ["", *[f"![{f.stem}]({f.name})" for f in figs], ""]
    (out / "report.md").write_text("\n".join(md))


def _mechanism_table(mech: dict) -> list[str]:
    md = [
        "## Mechanism diagnostics (per-trajectory means)",
        "",
        "| component | successful | wrong language | failed | Wilcoxon p (succ vs wrong) "
        "| Mann–Whitney p (succ vs fail) |",
        "|---|---|---|---|---|---|",
    ]
    for k, label in (
        ("raw", "raw r_t"),
        ("angular", "angular a_t"),
        ("abs_log_ratio", "abs log ρ_t"),
    ):
        e = mech[k]
        md.append(
            f"| {label} | {e['success']:+.3f} | {e['wrong_language']:+.3f} | "
            f"{e['failure']:+.3f} | {e.get('wilcoxon_p', float('nan')):.2g} | "
            f"{e['mannwhitney_p']:.2g} |"
        )
    return md


def breakdown_tables(results: dict) -> list[str]:
    """Markdown for the per-protocol / family / task / camera AUCs and the paired probes."""
    methods = [
        m
        for m in (
            "Dream2Reward",
            "angle-only",
            "progress-regression",
            "progress head",
            *(k for k in results["methods"] if k.endswith("·progress")),  # --progress-weight
            ENV_REWARD,
        )
        if m in results["methods"]
    ]
    md: list[str] = []
    for key, title in (
        ("protocol", "AUC by episode protocol"),
        ("family", "AUC by failure family (the family against the experts of its protocols)"),
        ("camera", "AUC by camera (INTERVAL:WxH; 3 env steps = 26.7 fps)"),
        ("viewpoint", "AUC by viewpoint (the recipe's camera placement, `data/viewpoint.py`)"),
        ("wording", "AUC by instruction wordings (`data/wordings.py`)"),
        ("task", "AUC by task"),
    ):
        rows = results["breakdown"].get(key, {})
        if key in ("viewpoint", "wording") and len(rows) < 2:
            continue  # one viewpoint or one kind of wording: the pooled figure says it all
        md += [
            f"## {title}",
            "",
            "| " + key + " | episodes | failed | " + " | ".join(methods) + " |",
        ]
        md.append("|---" * (3 + len(methods)) + "|")
        for name, r in rows.items():
            md.append(
                f"| {name} | {r['episodes']} | {r['failures']} | "
                + " | ".join(f"{r[m]:.3f}" for m in methods)
                + " |"
            )
        md.append("")
    d = results.get("direction", {})
    if d:
        md += ["## Direction: forward vs time-reversed expert clips", ""]
        md += ["| method | clips | AUC | mean forward | mean reversed |", "|---|---|---|---|---|"]
        md += [
            f"| {m} | {r['episodes']} | {r['auc']:.3f} | {r['mean_forward']:+.3f} "
            f"| {r['mean_reversed']:+.3f} |"
            for m, r in d.items()
        ]
        md.append("")
        views = results.get("direction_by_viewpoint", {})
        if len(views) > 1:
            md += ["| viewpoint | method | clips | AUC | mean forward | mean reversed |"]
            md.append("|---|---|---|---|---|---|")
            md += [
                f"| {v} | {m} | {r['episodes']} | {r['auc']:.3f} | {r['mean_forward']:+.3f} "
                f"| {r['mean_reversed']:+.3f} |"
                for v, by in views.items()
                for m, r in by.items()
            ]
            md.append("")
    ps = results.get("post_success", {})
    if ps:
        md += ["## After success: expert vs the same seed disturbed or undone (fixed protocol)", ""]
        md += ["| mode | pairs | method | expert higher | AUC | mean expert | mean after |"]
        md.append("|---|---|---|---|---|---|---|")
        for mode, r in ps.items():
            for m in methods:
                if m in r:
                    e = r[m]
                    md.append(
                        f"| {mode} | {r['pairs']} | {m} | {e['expert_higher']:.2f} "
                        f"| {e['auc']:.3f} | {e['mean_expert']:+.3f} "
                        f"| {e['mean_post_success']:+.3f} |"
                    )
        md.append("")
    if results.get("hold"):
        md += ["## Holding a finished task (fixed protocol, mean raw reward)", ""]
        more = results.get("hold_combined", {})  # {method: {behaviour: mean}}
        md += [f"| behaviour | mean raw |{''.join(f' {m} |' for m in more)}"]
        md += ["|---|---|" + "---|" * len(more)]
        md += [
            f"| {k} | {v:+.3f} |" + "".join(f" {h[k]:+.3f} |" for h in more.values())
            for k, v in results["hold"].items()
        ]
        md.append("")
    lr = results.get("log_ratio", {})
    if lr:
        md += ["## Magnitude calibration: log ρ of successful expert transitions", ""]
        md += [
            "| protocol | transitions | median abs log ρ | p90 | median signed |",
            "|---|---|---|---|---|",
        ]
        md += [
            f"| {k} | {v['transitions']} | {v['median_abs']:.3f} | {v['p90_abs']:.3f} "
            f"| {v['median_signed']:+.3f} |"
            for k, v in lr.items()
        ]
        md.append("")
    return md


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _rendered_by(runs: list[dict]) -> list[str]:
    """One phrase per distinct stack or source that made the dataset (data.provenance)."""
    seen = []
    for r in runs:
        v, recipe = r.get("versions", {}), r.get("recipe", {})
        if recipe.get("generator", "metaworld") == "metaworld":
            gl = r.get("gl_driver") or {}
            line = (
                f"rendered with metaworld {v.get('metaworld')}, mujoco {v.get('mujoco')}, "
                f"numpy {v.get('numpy')} on {r.get('machine')} "
                f"({', '.join(r.get('simd', [])) or 'no SIMD recorded'})"
                + (f", OpenGL {gl['version']} / {gl['renderer']}" if gl else "")
            )
        else:
            used = [f"{k} {x}" for k, x in v.items() if x]
            line = f"imported from {recipe.get('src')} by `d2r data {recipe['generator']}`"
            line += f" ({', '.join(used)})" if used else ""
        if line not in seen:
            seen.append(line)
    return ["", "Dataset " + "; then ".join(seen) + "."] if seen else []


def _roc(out: Path, streams: dict, success: np.ndarray) -> Path:
    from sklearn.metrics import roc_curve

    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 5))
    styles = ["-", "--", ":", "-.", (0, (5, 1)), (0, (3, 1, 1, 1)), (0, (1, 2))]
    for n, (name, st) in enumerate(streams.items()):
        fpr, tpr, _ = roc_curve(~success, -np.array([s.mean() for s in st]))
        ax.plot(fpr, tpr, label=name, ls=styles[n % len(styles)], lw=1.5)
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("failure detection rate")
    ax.legend(fontsize=7)
    ax.set_title("Failure-detection ROC")
    fig.tight_layout()
    fig.savefig(out / "roc.png", dpi=110)
    plt.close(fig)
    return out / "roc.png"


def _traces(out: Path, streams: dict, clocks: dict, examples: dict) -> Path:
    plt = _plt()
    names = list(streams)
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 1.8 * len(names)), squeeze=False)
    for ax, name in zip(axes[:, 0], names, strict=True):
        for key, color in (("success", "tab:green"), ("failure", "tab:red")):
            if key in examples:
                s, t = streams[name][examples[key]["index"]], clocks[name][examples[key]["index"]]
                ax.plot(t, s, color=color, alpha=0.25, lw=1)
                ax.plot(
                    t,
                    ema_smooth(s),
                    color=color,
                    lw=2,
                    label=f"{key}: {examples[key]['id']} (thin: per step, thick: EMA 0.35)",
                )
        ax.set_ylabel(name, fontsize=8)
    if examples:
        axes[0, 0].legend(fontsize=7)
        task = examples.get("success", examples.get("failure", {})).get("task", "")
        axes[0, 0].set_title(f"one task, same seed and protocol: {task}", fontsize=8)
    else:
        axes[0, 0].set_title(
            "no success and failure of one task, seed and protocol in this dataset to compare",
            fontsize=8,
        )
    axes[-1, 0].set_xlabel(
        "seconds from the episode's first frame (each reward at the end of its transition: "
        "grid steps, env steps for the env reward; EMA 0.35 for display only)"
    )
    fig.tight_layout()
    fig.savefig(out / "traces.png", dpi=100)
    plt.close(fig)
    return out / "traces.png"


def _log_ratio_hist(out: Path, log_ratio: dict) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.2))
    for name, arrs in log_ratio.items():
        if arrs:
            x = np.concatenate(arrs)
            ax.hist(x, bins=60, range=(-4, 4), histtype="step", lw=1.5, density=True, label=name)
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel("log ρ = log ‖v‖ - log ‖u‖  (> 0: predicted motion longer than observed)")
    ax.set_ylabel("density")
    ax.set_title("Successful expert transitions")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "log_ratio.png", dpi=100)
    plt.close(fig)
    return out / "log_ratio.png"


COMPONENT_AXIS = {
    "raw": "episode mean of raw reward r",
    "abs_log_ratio": "episode mean of |log ρ| (magnitude error)",
    "angular": "episode mean of angular agreement a",
}


def _boxes(out: Path, comp: dict, wrong: dict, success: np.ndarray) -> Path:
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.5))
    for ax, k in zip(axes, ("raw", "abs_log_ratio", "angular"), strict=True):
        x = np.array(comp[k])
        groups = [x[success], np.array([w for _, w in wrong[k]]), x[~success]]
        ax.boxplot(groups, tick_labels=["successful", "wrong language", "failed"])
        ax.set_title(k)
        ax.set_ylabel(COMPONENT_AXIS[k], fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "components.png", dpi=100)
    plt.close(fig)
    return out / "components.png"
