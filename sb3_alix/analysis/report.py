"""Outputs of the offline experiment: Table 2 beside the paper's, Figures 2/3/7 as PNGs, raw curves.

:func:`write_outputs` takes the ``results`` dict of :func:`sb3_alix.analysis.offline.run_experiment`
and writes into one folder ``table.md``, ``results.json``, ``curves.csv``, ``fig2_td_loss.png``,
``fig3_q_pearson.png`` and ``fig7_nd.png``. ``python -m sb3_alix.analysis.report RESULTS.json``
redraws them from a saved ``results.json`` (:func:`load_results`).
"""

from __future__ import annotations

import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sb3_alix.analysis.agents import AGENTS  # noqa: E402
from sb3_alix.commands import option, parse_options, parser_for, run_command  # noqa: E402
from sb3_alix.common.log_keys import SHIFT, alix_key  # noqa: E402

# The paper's setting for each entry of the scale table (section 3.2, appendix B.1 and B.3).
PAPER_SCALE_TEXT = {
    "transitions": "15,000",
    "eval_steps": "10-20k (until the TD loss converged)",
    "improve_steps": "5-10k",
    "batch_size": "256 (DrQ-v2)",
    "seeds": "4 (appendix B.3)",
    "image_size": "84",
    "fast_render": "full rendering",
    "eval_episodes": "not stated",
    "fixed_batch": "not stated (Jacobian: 128)",
    "heldout_transitions": "none (ours)",
}
SCALE_ROWS = {
    "transitions": "transitions N (uniform random policy, cheetah_run)",
    "eval_steps": "policy-evaluation (SARSA) SGD steps K",
    "improve_steps": "policy-improvement SGD steps M",
    "batch_size": "batch size",
    "seeds": "seeds",
    "image_size": "image size (pixels, 3 stacked RGB frames)",
    "fast_render": "rendering",
    "eval_episodes": "evaluation episodes per seed",
    "fixed_batch": "fixed batch for the curves",
    "heldout_transitions": "held-out transitions (next data seed), for the held-out curves",
}
PAPER_JACOBIAN_RATIO = 2.85  # non-augmented / augmented encoder Jacobian norm (section 3.3)


def load_results(path: Path | str) -> dict:
    """A saved ``results.json`` (:func:`write_outputs`)."""
    return json.loads(Path(path).read_text())


def seed_runs(results: dict, name: str) -> list[dict]:
    return list(results["agents"][name]["seeds"].values())


def final_value(run: dict, key: str) -> float:
    value = run["evaluation"][-1].get(key)  # absent: a run without held-out data
    return math.nan if value is None else value  # results.json stores nan as null


def summary(results: dict, name: str) -> dict[str, float]:
    """Table 2's numbers for one agent: means over seeds; return ± std over seeds (population);
    with a single seed the ± is the std over its evaluation episodes."""
    runs = seed_runs(results, name)
    per_seed = np.array([np.mean(r["returns"]) for r in runs])
    spread = np.std(per_seed) if len(runs) > 1 else np.std(runs[0]["returns"])
    out = {
        "td_loss": float(np.mean([r["final_td_loss"] for r in runs])),
        "policy_loss": float(np.mean([r["final_policy_loss"] for r in runs])),
        "return_mean": float(per_seed.mean()),
        "return_std": float(spread),
    }
    for key in (
        "pearson_q_target",
        "pearson_q_mc",
        "heldout_pearson_q_target",
        "heldout_pearson_q_mc",
        "q_mean",
        "q_std",
        "nd_instant_released",
        "nd_accumulated_released",
        "nd_instant_paper",
        "jacobian_frobenius",
    ):
        out[key] = float(np.mean([final_value(r, key) for r in runs]))
    return out


def _fmt(value: float | None, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}f}"


def _scale_value(config: dict, key: str) -> str:
    value = config.get(key)
    if value is None:
        return "-"
    if key == "seeds":
        return f"{len(value)} ({', '.join(map(str, value))})"
    if key == "fast_render":
        return "no shadows / reflections (fast_render)" if value else "full rendering"
    return f"{value:,}" if isinstance(value, int) else str(value)


def markdown_table(results: dict) -> str:
    """``table.md``: the scale used vs the paper's, Table 2 beside the paper's, the diagnostics."""
    config, data = results["config"], results["data"]
    lines = [
        "# Offline self-overfitting experiment (Cetin et al. 2022, section 3.2, Table 2)",
        "",
        f"Scale: **{config['scale']}**. Command: `{results['command']}`",
        "",
        "| setting | this run | paper |",
        "|---|---|---|",
    ]
    for key, label in SCALE_ROWS.items():
        lines.append(f"| {label} | {_scale_value(config, key)} | {PAPER_SCALE_TEXT[key]} |")
    lines += [
        f"| device, torch threads, seed workers | {results['device']}, {results['threads']}, "
        f"{results.get('workers', 1)} | GPU |",
        f"| wall time (collection + all runs) | {results['seconds'] / 60:.1f} min | - |",
        "",
        f"Data: {data['transitions']:,} transitions, {data['episodes']} completed episodes of "
        f"{data['episode_length']} agent steps (action repeat 2); episode returns of the random policy: "
        f"mean {data['episode_return_mean']:.1f}, best {data['episode_return_best']:.1f} (paper: best 10.8). "
        f"{data['zero_reward_fraction']:.1%} of the rewards are exactly 0. "
        f"{'Loaded from the cache' if data['cached'] else 'Collected'}: `{data['path']}`.",
        "",
        "## Table 2: ours beside the paper's",
        "",
        "| Agent | Final TD loss | (paper) | Final policy loss | (paper) | Return | (paper) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in results["agents"]:
        spec, ours = AGENTS[name], summary(results, name)
        paper = spec.paper
        paper_return = "-" if paper is None else f"{paper.return_mean:.1f} ± {paper.return_std:.1f}"
        lines.append(
            f"| {spec.label} | {_fmt(ours['td_loss'], 4)} | {_fmt(paper and paper.td_loss)} "
            f"| {_fmt(ours['policy_loss'], 2)} | {_fmt(paper and paper.policy_loss, 2)} "
            f"| {ours['return_mean']:.1f} ± {ours['return_std']:.1f} | {paper_return} |"
        )
    augmented_jacobian = (
        summary(results, "augmented")["jacobian_frobenius"] if "augmented" in results["agents"] else math.nan
    )
    lines += [
        "",
        "Final TD loss: DrQ-v2's critic loss (sum of both heads' mean squared SARSA errors) averaged over "
        "the last logging interval of policy evaluation; the norm-r agent's is in standardised reward "
        "units. Final policy loss: `-min(Q1, Q2)` of the actor's actions averaged over the last logging "
        "interval of policy improvement. Return: undiscounted episode return of the deterministic actor on "
        f"the real env, mean over seeds of each seed's mean over {config['eval_episodes']} episodes, ± the "
        "std over seeds (over episodes when there is one seed). All numbers are means over seeds.",
        "",
        f"## Critic at the end of policy evaluation (fixed batch of {config['fixed_batch']})",
        "",
        "| Agent | Pearson(Q, target) | Pearson(Q, MC return) | held-out: Pearson(Q, target) "
        "| held-out: Pearson(Q, MC return) | Q mean | Q std | ND released | "
        "ND released, accumulated | ND paper | Jacobian norm | Jacobian / augmented |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in results["agents"]:
        s = summary(results, name)
        ratio = s["jacobian_frobenius"] / augmented_jacobian
        lines.append(
            f"| {AGENTS[name].label} | {_fmt(s['pearson_q_target'])} | {_fmt(s['pearson_q_mc'])} "
            f"| {_fmt(s['heldout_pearson_q_target'])} | {_fmt(s['heldout_pearson_q_mc'])} "
            f"| {_fmt(s['q_mean'])} | {_fmt(s['q_std'])} | {_fmt(s['nd_instant_released'])} "
            f"| {_fmt(s['nd_accumulated_released'])} | {_fmt(s['nd_instant_paper'], 1)} "
            f"| {_fmt(s['jacobian_frobenius'], 2)} | {_fmt(ratio, 2)} |"
        )
    lines += [
        "",
        "Self-overfitting (section 3.2) reads as Pearson(Q, target) near 1 with a low Pearson(Q, MC return). "
        "The first two correlations are on the fixed batch of training transitions (as the paper's); the "
        "held-out ones on a fixed batch of episodes of the same random policy that policy evaluation never "
        f"saw ({_heldout_text(results)}). SARSA with the data's next action has the training transitions' "
        "own MC returns as its tabular fixed point, so on training transitions a critic that memorises its "
        "data also correlates with their returns; held out, only what generalises does. "
        "Q and the Pearson correlations use the encoder in eval mode; ND is of the critic loss's gradient "
        "w.r.t. the final feature map with the regularisers on (released form: mean log(1 + noise/signal); "
        "paper form: mean noise/centre^2), accumulated = of a per-position EMA (0.9) of the batch-mean "
        "gradient over the measurements. The paper reports the non-augmented encoder's Jacobian norm "
        f"{PAPER_JACOBIAN_RATIO}x the augmented one's. Plots: `fig3_q_pearson.png`, `fig7_nd.png`, "
        "`fig2_td_loss.png`; raw curves: `curves.csv`, `results.json`.",
        "",
    ]
    return "\n".join(lines)


def _heldout_text(results: dict) -> str:
    heldout = results.get("heldout_data")
    if not heldout:
        return "none in this run"
    return f"{heldout['transitions']:,} transitions, {heldout['episodes']} episodes, random-policy return mean {heldout['episode_return_mean']:.1f}"


def _curves(results: dict, name: str, key: str, phase: str = "evaluation") -> tuple[np.ndarray, np.ndarray]:
    """Steps and the ``(seeds, steps)`` values of one metric (``nan`` where a row lacks it)."""
    runs = seed_runs(results, name)
    steps = np.array([row["step"] for row in runs[0][phase]])
    values = np.array(
        [[np.nan if row.get(key) is None else row[key] for row in r[phase]] for r in runs], float
    )
    return steps, values


def _seed_mean(values: np.ndarray) -> np.ndarray:
    """Mean over seeds ignoring ``nan`` (``nan`` where every seed has one, without a warning)."""
    counts = np.sum(~np.isnan(values), axis=0)
    return np.where(counts > 0, np.nansum(values, axis=0) / np.maximum(counts, 1), np.nan)


def _plot_metric(
    ax,
    results: dict,
    key: str,
    phase: str = "evaluation",
    style: str = "-",
    label_suffix: str = "",
    seeds: bool = True,
):
    """Mean over seeds and, with ``seeds``, each seed (thin) of ``key`` for every agent that has it."""
    for i, name in enumerate(results["agents"]):
        steps, values = _curves(results, name, key, phase)
        if np.isnan(values).all():
            continue
        color = f"C{i}"
        if seeds and len(values) > 1:
            for v in values:
                ax.plot(steps, v, style, color=color, alpha=0.25, linewidth=0.8)
        ax.plot(steps, _seed_mean(values), style, color=color, label=AGENTS[name].label + label_suffix)


def plot_q_pearson(results: dict, path: Path) -> None:
    """Figure 3: Q on the fixed batch (median, 10-90% band), Pearson(Q, target), Pearson(Q, MC);
    and Pearson(Q, MC) on the held-out episodes."""
    fig, axes = plt.subplots(2, 2, figsize=(13, 9))
    axes = axes.ravel()
    for i, name in enumerate(results["agents"]):
        if AGENTS[name].reward_norm:
            continue  # its Q is in standardised reward units
        steps, median = _curves(results, name, "q_median")
        _, low = _curves(results, name, "q_p10")
        _, high = _curves(results, name, "q_p90")
        color = f"C{i}"
        axes[0].fill_between(steps, low.mean(0), high.mean(0), color=color, alpha=0.15)
        axes[0].plot(steps, median.mean(0), color=color, label=AGENTS[name].label)
    axes[0].set_title("Q(s, a) on the fixed batch: median, 10-90% band (not norm r)")
    _plot_metric(axes[1], results, "pearson_q_target")
    axes[1].set_title("Pearson(Q, SARSA target)")
    _plot_metric(axes[2], results, "pearson_q_mc")
    axes[2].set_title("Pearson(Q, Monte-Carlo return)")
    _plot_metric(axes[3], results, "heldout_pearson_q_mc")
    axes[3].set_title("Pearson(Q, Monte-Carlo return), held-out episodes")
    _finish(fig, axes, results, path)


def plot_nd(results: dict, path: Path) -> None:
    """Figure 7: ND of the feature-map gradient, instantaneous (solid) and accumulated (dashed),
    means over seeds; A-LIX's S where present."""
    shift = alix_key(SHIFT)
    has_s = any(not np.isnan(_curves(results, n, shift)[1]).all() for n in results["agents"])
    fig, axes = plt.subplots(1, 3 if has_s else 2, figsize=(16 if has_s else 11, 4.5))
    for ax, form in zip(axes, ("released", "paper"), strict=False):
        _plot_metric(ax, results, f"nd_instant_{form}", seeds=False)
        _plot_metric(ax, results, f"nd_accumulated_{form}", style="--", label_suffix=" (accum.)", seeds=False)
        ax.set_title(f"ND of the final feature map's gradient ({form} form)")
    axes[1].set_yscale("log")
    if has_s:
        _plot_metric(axes[2], results, shift)
        axes[2].set_title("A-LIX S (pixels)")
    _finish(fig, axes, results, path)


def plot_td_loss(results: dict, path: Path) -> None:
    """Figure 2: TD loss in training, and the fixed batch's TD error on zero / non-zero rewards."""
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.5))
    for ax, key, title in zip(
        axes,
        ("td_loss", "td_loss_zero_reward", "td_loss_nonzero_reward"),
        ("training TD loss", "TD error, zero-reward transitions", "TD error, non-zero-reward transitions"),
        strict=True,
    ):
        _plot_metric(ax, results, key)
        ax.set_title(title)
        ax.set_yscale("log")
    _finish(fig, axes, results, path)


def _finish(fig, axes, results: dict, path: Path) -> None:
    for ax in axes:
        ax.set_xlabel("policy-evaluation SGD step")
        ax.grid(alpha=0.3)
    richest = max(axes, key=lambda ax: len(ax.get_legend_handles_labels()[0]))  # the legend naming most
    if richest.get_legend_handles_labels()[0]:
        richest.legend(fontsize=7, loc="best")
    c = results["config"]
    fig.suptitle(
        f"offline cheetah_run, {c['scale']} scale: N={c['transitions']:,}, K={c['eval_steps']:,}, "
        f"batch {c['batch_size']}, {c['image_size']}px, {len(c['seeds'])} seed(s) (lines: mean over seeds; thin: seeds)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_curves_csv(results: dict, path: Path) -> None:
    """One row per (agent, seed, phase, step) with every recorded metric."""
    rows = []
    for name, agent in results["agents"].items():
        for seed, run in agent["seeds"].items():
            for phase in ("evaluation", "improvement"):
                rows += [{"agent": name, "seed": seed, "phase": phase, **row} for row in run[phase]]
    columns = list(dict.fromkeys(key for row in rows for key in row))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, restval="")
        writer.writeheader()
        writer.writerows(rows)


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def write_outputs(results: dict, out_dir: Path | str) -> Path:
    """Write the table, plots and raw curves; returns the path of ``table.md``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps(_json_safe(results), indent=1))
    write_curves_csv(results, out_dir / "curves.csv")
    plot_q_pearson(results, out_dir / "fig3_q_pearson.png")
    plot_nd(results, out_dir / "fig7_nd.png")
    plot_td_loss(results, out_dir / "fig2_td_loss.png")
    table = out_dir / "table.md"
    table.write_text(markdown_table(results))
    return table


PROG = "python -m sb3_alix.analysis.report"


@dataclass(frozen=True)
class RedrawOptions:
    """The options of ``python -m sb3_alix.analysis.report``."""

    results: Path = option(
        help="a results.json written by python -m sb3_alix.analysis.offline", flags=("RESULTS",)
    )
    out: Path | None = option(None, help="output folder; None: the results' folder")

    def __post_init__(self) -> None:
        if not self.results.is_file():
            raise ValueError(f"RESULTS {self.results}: no such file")


def redraw(argv: list[str]) -> None:
    """Write the outputs of the saved results the command line ``argv`` names; prints ``table.md``'s path."""
    options = parse_options(
        RedrawOptions,
        argv,
        parser_for(RedrawOptions, PROG, "Redraw the offline experiment's outputs from its results.json."),
    )
    print(write_outputs(load_results(options.results), options.out or options.results.parent))


def main(argv: list[str] | None = None) -> int:
    """The command; returns the exit status (2, with one line: a bad input)."""
    return run_command(PROG, redraw, argv)


if __name__ == "__main__":
    sys.exit(main())
