"""Figures from result files (matplotlib, headless)."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def read_progress(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a run's progress.csv as float arrays (empty cells -> NaN)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {key: np.array([float(r[key]) if r[key] not in ("", None) else np.nan for r in rows]) for key in rows[0]}


def plot_learning_curves(
    runs: dict[str, list[Path]], out: str | Path, *, column: str = "mean_return", title: str = ""
) -> None:
    """Mean ± std over seeds of ``column`` against env steps, one line per label in ``runs``."""
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    for label, paths in runs.items():
        curves = [read_progress(p) for p in paths]
        curves = [c for c in curves if c]
        if not curves:
            continue
        n = min(len(c["env_steps"]) for c in curves)
        steps = curves[0]["env_steps"][:n]
        values = np.stack([c[column][:n] for c in curves])
        mean = np.nanmean(values, axis=0)
        ax.plot(steps, mean, label=f"{label} (n={len(curves)})")
        if len(curves) > 1:
            std = np.nanstd(values, axis=0)
            ax.fill_between(steps, mean - std, mean + std, alpha=0.25)
    ax.set_xlabel("env steps")
    ax.set_ylabel(
        {
            "mean_return": "mean episode return (sum of v_x per step)",
            "mean_forward_velocity": "forward velocity [m/s]",
        }.get(column, column)
    )
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def plot_checkpoint_curves(evaluations: dict[str, list[dict]], out: str | Path, *, title: str = "", terrain: str = ""):
    """Each run's evaluated checkpoints (``hexnewton.study.checkpoint_curves``): mean return with its 95 %
    interval against env steps (log scale) and against training time [s], one line per run."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), dpi=120, sharey=True)
    for name, rows in evaluations.items():
        rows = [r for r in rows if r["env_steps"] is not None]
        if not rows:
            continue
        mean = np.array([r["mean_return"] for r in rows])
        half = np.array([1.96 * r["std_return"] / np.sqrt(max(r["episodes"], 1)) for r in rows])
        for ax, x in zip(axes, ("env_steps", "training_s")):
            ax.errorbar([r[x] for r in rows], mean, yerr=half, marker=".", capsize=2, label=name)
    axes[0].set_xscale("log")
    axes[0].set_xlabel("env steps")
    axes[1].set_xlabel("training time [s]")
    axes[0].set_ylabel(f"evaluation return{', ' + terrain if terrain else ''} (mean, 95 %)")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def plot_throughput(records: list[dict], out: str | Path, title: str = "") -> None:
    """env-steps/s against env count: simulation alone and full PPO training per architecture."""
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    series: dict[str, list[tuple[int, float]]] = {}
    for r in records:
        label = "simulation alone (random actions)" if r["mode"] == "sim" else f"PPO training, {r['arch']}"
        series.setdefault(label, []).append((r["num_envs"], r["env_steps_per_s"]))
    for label, points in series.items():
        points.sort()
        ax.plot([p[0] for p in points], [p[1] for p in points], marker="o", label=label)
    ax.set_xscale("log", base=2)
    ax.set_xlabel("envs")
    ax.set_ylabel("env steps / s")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def wall_clock(data: dict[str, np.ndarray]) -> np.ndarray:
    """[s] a run's training time at each progress row: its iterations' collection and update times summed (what
    PPO's and SHAC's progress.csv both record; start-up and checkpoints left out). A row stands for the iterations
    since the row before it, so a file thinned for git (``export_study.py``) counts the ones it left out at its
    kept rows' times."""
    per_iteration = np.nan_to_num(data["collect_s"]) + np.nan_to_num(data["update_s"])
    iterations = np.diff(data["iteration"], prepend=0.0) if "iteration" in data else np.ones_like(per_iteration)
    return np.cumsum(per_iteration * iterations)


def plot_progress_columns(
    progress: str | Path | list,
    columns: list[str],
    out: str | Path,
    title: str = "",
    x: str = "env_steps",
    labels: list[str] | None = None,
) -> None:
    """One panel per ``progress.csv`` column (e.g. a soak run's GPU memory and guarded resets), one line per run of
    ``progress`` (a path or a list of them), against env steps or (``x="wall_clock"``) training time [s]."""
    paths = [progress] if isinstance(progress, (str, Path)) else list(progress)
    runs = [read_progress(path) for path in paths]
    for path, data in zip(paths, runs):
        missing = [c for c in columns if c not in data]
        if missing:
            raise KeyError(f"{path} has no column(s) {missing}; it has {sorted(data)}")
    fig, axes = plt.subplots(
        len(columns), 1, figsize=(6.5, 1.9 * len(columns) + 0.6), dpi=120, sharex=True, squeeze=False
    )
    for i, data in enumerate(runs):
        along = wall_clock(data) if x == "wall_clock" else data["env_steps"]
        for ax, column in zip(axes[:, 0], columns):
            label = labels[i] if labels else None
            ax.plot(along, data[column], lw=1.2, label=label, marker="." if len(along) < 30 else None)
    for ax, column in zip(axes[:, 0], columns):
        ax.set_ylabel(column, fontsize=8)
        ax.grid(alpha=0.3)
    if labels and len(runs) > 1:
        axes[0, 0].legend(fontsize=7)
    axes[-1, 0].set_xlabel("training time [s]" if x == "wall_clock" else "env steps")
    axes[0, 0].set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def plot_forest(rows: list[dict], out: str | Path, *, title: str = "", xlabel: str = "") -> None:
    """One row per ``rows`` entry: its ``difference`` with the interval ``low``..``high`` and ``label`` (top to
    bottom in the given order), a line at zero, the Welch p beside each interval."""
    longest_label = max((len(row["label"]) for row in rows), default=0)
    fig, ax = plt.subplots(figsize=(4.5 + 0.07 * longest_label, 0.55 * len(rows) + 1.4), dpi=120)
    y = np.arange(len(rows))[::-1]
    for yi, row in zip(y, rows):
        ax.errorbar(
            row["difference"],
            yi,
            xerr=[[row["difference"] - row["low"]], [row["high"] - row["difference"]]],
            fmt="o",
            color="C0" if yi != y[0] else "C3",
            capsize=3,
        )
        ax.annotate(
            f"p = {row['welch_p']:.2g}",
            (row["high"], yi),
            xytext=(6, 0),
            textcoords="offset points",
            va="center",
            fontsize=8,
        )
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_yticks(y, [row["label"] for row in rows])
    ax.set_xlabel(xlabel)
    ax.set_title(title, fontsize=10)
    ax.margins(x=0.25)
    fig.tight_layout()
    fig.savefig(out, bbox_inches="tight")  # the p values beside the widest interval stay on the figure
    plt.close(fig)
