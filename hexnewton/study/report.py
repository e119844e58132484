"""A study's statistics, figures and markdown report (Table II beside the paper's, learning curves, violins, the
PPO set-up, episode ends), and the factor ablation's table and forest plot (``scripts/report.py`` is its command
line)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from hexnewton.cli import parse_options
from hexnewton.config import training_overrides
from hexnewton.errors import ConfigError
from hexnewton.stats import (
    compare_architectures,
    difference_of_means,
    learning_curve_marker,
    mean_curve,
    shift_of_difference,
)
from hexnewton.study.options import REPORT_OPTIONS
from hexnewton.study.profiles import FALL_MEASURES, body_contact_is_a_fall

PAPER = {  # REFERENCE.md: (eval terrain, train terrain) -> (decentralized mean, std, centralized mean, std, Welch p)
    ("flat", "flat"): (657.11, 68.07, 546.70, 131.23, 0.011),
    ("flat", "rough_010"): (492.69, 79.22, 441.50, 48.00, 0.050),
    ("rough_010", "flat"): (397.91, 83.87, 334.06, 112.94, 0.102),
    ("rough_010", "rough_010"): (424.30, 40.09, 382.42, 51.23, 0.023),
}
PAPER_TOP10_P, PAPER_EFFECT, PAPER_REACHED = 0.041, 1.02, (2187, 5000)
PHASE_NAMES = {
    "eval_s": "evaluation",
    "train_s": "training (every terrain and architecture at once)",
    "train_flat_s": "training on flat",
    "train_rough_010_s": "training on rough_010",
}
# REFERENCE.md, baselines ppo2: 1 env, 1024 steps per update, 32 minibatches, 10 epochs, lr 1e-4 constant, 5000 updates
PAPER_PPO = {
    "envs": 1,
    "steps_per_env": 1024,
    "batch": 1024,
    "minibatches": 32,
    "minibatch": 32,
    "epochs": 10,
    "learning_rate": "1e-4 constant",
    "updates": 5000,
}


def read_csv(path: Path) -> list[dict]:
    if not path.is_file():
        raise ConfigError(f"result file {path} is missing; run scripts/study.py first")
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except (OSError, csv.Error, UnicodeDecodeError) as err:
        raise ConfigError(f"result file {path} cannot be read: {err}") from None
    if not rows:
        raise ConfigError(f"result file {path} is empty")
    return rows


ARCHS = ("centralized", "decentralized")


def check_both_architectures(study: Path, summary: list[dict]) -> None:
    """Refuse, before anything is written, a study the report cannot compare: every (trained on, evaluated on) of
    summary.csv needs controllers of both architectures, and every training terrain both architectures' learning
    curves (a study made one architecture per call is reported once the last call is done)."""
    for tr, ev in sorted({(r["train_terrain"], r["eval_terrain"]) for r in summary}):
        missing = [
            a
            for a in ARCHS
            if not any(r["arch"] == a and r["train_terrain"] == tr and r["eval_terrain"] == ev for r in summary)
        ]
        if missing:
            raise ConfigError(
                f"{study / 'summary.csv'} has no {' or '.join(missing)} controllers trained on {tr} and "
                f"evaluated on {ev}; the report compares both architectures (run scripts/study.py for the missing ones)"
            )
    for tr in sorted({r["train_terrain"] for r in summary}):
        for arch in ARCHS:
            if not progress_files(study, tr, arch):
                raise ConfigError(f"no learning curves for {arch} under {study / 'train' / tr}")


def scores(summary: list[dict], arch: str, eval_terrain: str, train_terrain: str) -> np.ndarray:
    return np.array(
        [
            float(r["mean_return"])
            for r in summary
            if r["arch"] == arch and r["eval_terrain"] == eval_terrain and r["train_terrain"] == train_terrain
        ]
    )


END_COLUMNS = (
    ("falls", "falls"),
    ("flips", "flips"),
    ("self_collisions", "self-collisions"),
    ("off_terrain", "off the terrain"),
    ("time_outs", "time-outs"),
    ("guarded_resets", "guarded resets"),
)
"""summary.csv columns that count how evaluation episodes ended, and their headings in the report."""


def falls_unrecorded(study: Path, summary: list[dict], settings: dict) -> set[tuple[str, str]]:
    """Read every evaluation file the summary was made from (each must still be there), and return the (controller,
    evaluation terrain) pairs whose falls ``summary.csv`` counts from how the episodes ended alone (files written
    before falls were recorded: no ``fell`` column), where that says nothing: a variant whose episodes go on after the
    body touches the ground (hexnewton.study.profiles.body_contact_is_a_fall)."""
    unrecorded = set()
    for r in summary:
        episodes = read_csv(study / "eval" / f"{r['controller']}_on_{r['eval_terrain']}.csv")
        if "fell" not in episodes[0]:
            unrecorded.add((r["controller"], r["eval_terrain"]))
    return set() if body_contact_is_a_fall(settings.get("profile", "scaled"), settings.get("swap", [])) else unrecorded


def episode_ends(summary: list[dict], falls_unknown: set[tuple[str, str]] = frozenset()) -> list[dict]:
    """Per (evaluated on, trained on, architecture): episodes, how they ended (counts summed over the controllers) and
    the mean distance walked [m]. A count that summary.csv lacks (studies from before it was recorded) is None, and
    so are the falls where a row's (controller, evaluation terrain) is in ``falls_unknown`` (falls_unrecorded)."""
    groups: dict[tuple, list[dict]] = {}
    for r in summary:
        groups.setdefault((r["eval_terrain"], r["train_terrain"], r["arch"]), []).append(r)
    rows = []
    for (ev, tr, arch), rs in sorted(groups.items()):
        row = {"eval_terrain": ev, "train_terrain": tr, "arch": arch, "episodes": sum(int(r["episodes"]) for r in rs)}
        for key, _ in END_COLUMNS:
            row[key] = sum(int(r[key]) for r in rs) if all(r.get(key) not in (None, "") for r in rs) else None
        if any((r.get("controller"), r["eval_terrain"]) in falls_unknown for r in rs):
            row["falls"] = None
        row["mean_distance"] = float(np.mean([float(r["mean_distance"]) for r in rs]))
        rows.append(row)
    return rows


def progress_files(study: Path, train_terrain: str, arch: str) -> list[Path]:
    """The progress.csv of every ``arch`` controller of ``study`` trained on ``train_terrain``, by seed name."""
    return sorted((study / "train" / train_terrain).glob(f"{arch}_s*/progress.csv"))


def learning_curves(
    study: Path, train_terrain: str
) -> dict[str, tuple[int, tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    """Per architecture: how many seeds trained on ``train_terrain``, and their mean curve (env steps, mean, std)."""
    paths = {a: progress_files(study, train_terrain, a) for a in ARCHS}
    return {a: (len(ps), mean_curve([read_csv(p) for p in ps])) for a, ps in paths.items()}


def draw_curves(ax, curves: dict, **line) -> None:
    """Each architecture's mean curve of ``curves`` (as learning_curves returns them) on ``ax``, with a ± std band."""
    for arch, (seeds, (steps, mean, std)) in curves.items():
        ax.plot(steps, mean, label=f"{arch} (n={seeds})", **line)
        ax.fill_between(steps, mean - std, mean + std, alpha=0.25)


def plot_curves(train_terrain: str, curves: dict, marker: dict | None, out: Path) -> None:
    """Draw ``curves`` (as learning_curves returns them) with ± std bands and the marker, if any."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4), dpi=120)
    draw_curves(ax, curves)
    if marker and marker.get("env_steps") is not None:
        ax.axvline(marker["env_steps"], color="k", ls="--", lw=1)
        ax.axhline(marker["centralized_final"], color="0.5", ls=":", lw=1)
        ax.annotate(
            f"decentralized reaches centralized final\nat {marker['env_steps']:,.0f} steps ({marker['fraction']:.0%})",
            (marker["env_steps"], marker["centralized_final"]),
            fontsize=7,
            xytext=(5, -30),
            textcoords="offset points",
        )
    ax.set_xlabel("env steps")
    ax.set_ylabel("mean episode return")
    ax.set_title(f"learning curves, trained on {train_terrain} (mean ± std over seeds)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def plot_ablation_curves(panels: list[tuple[str, dict]], out: Path) -> None:
    """One panel per study of the ablation (its label and its curves as learning_curves returns them), both
    architectures' mean training curves with ± std bands, on shared axes so that the studies compare at a glance."""
    import textwrap

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(4, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(3.2 * cols, 2.8 * rows + 0.4), dpi=120, sharex=True, sharey=True, squeeze=False
    )
    for ax, (label, curves) in zip(axes.flat, panels):
        draw_curves(ax, curves, lw=1)
        ax.set_title(textwrap.fill(label, 34), fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="lower right")
    for ax in axes.flat[len(panels) :]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("env steps per controller")
    for ax in axes[:, 0]:
        ax.set_ylabel("training return")
    fig.suptitle("trained on flat: mean episode return of training (mean ± std over seeds)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def score_label(summary: list[dict]) -> str:
    """The violins' axis label, with the episodes per controller the summary holds."""
    counts = sorted({int(r["episodes"]) for r in summary})
    episodes = str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
    return f"controller score (mean return, {episodes} episodes)"


def summary_terrains(summary: list[dict]) -> tuple[list[str], list[str]]:
    """The evaluation terrains and the training terrains the summary holds, each sorted by name."""
    return sorted({r["eval_terrain"] for r in summary}), sorted({r["train_terrain"] for r in summary})


def violin_grid(summary: list[dict]) -> list[list[tuple[str, str]]]:
    """The violins' panels as (eval terrain, train terrain) pairs: one row per training terrain and one column per
    evaluation terrain the summary holds (the full study's 2 x 4, which contains the paper's four conditions)."""
    eval_terrains, train_terrains = summary_terrains(summary)
    return [[(ev, tr) for ev in eval_terrains] for tr in train_terrains]


def plot_violins(summary: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = violin_grid(summary)
    rows, cols = len(grid), len(grid[0])
    fig, axes = plt.subplots(rows, cols, figsize=(2.75 * cols + 0.5, 3.5 * rows), dpi=120, sharey=True, squeeze=False)
    for ax, (ev, tr) in zip(axes.flat, (pair for row in grid for pair in row)):
        data = [scores(summary, a, ev, tr) for a in ("decentralized", "centralized")]
        if all(len(d) > 1 for d in data):
            ax.violinplot(data, showmeans=True)
        for i, d in enumerate(data):
            ax.scatter(np.full(len(d), i + 1), d, s=8, color="k", zorder=3)
        ax.set_xlim(0.5, 2.5)
        ax.set_xticks([1, 2], ["decentral", "central"])
        ax.set_title(f"eval {ev}\ntrained {tr}", fontsize=9)
        ax.grid(alpha=0.3)
    for row_axes in axes:
        row_axes[0].set_ylabel(score_label(summary))
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def architecture_table(summary: list[dict]) -> list[dict]:
    """Table II: per (evaluated on, trained on) the two architectures' scores compared (compare_architectures)."""
    eval_terrains, train_terrains = summary_terrains(summary)
    table = []
    for ev in eval_terrains:
        for tr in train_terrains:
            d, c = scores(summary, "decentralized", ev, tr), scores(summary, "centralized", ev, tr)
            table.append({"eval_terrain": ev, "train_terrain": tr, **compare_architectures(d, c)})
    return table


def ppo_setup(study: Path, train_terrains: list[str]) -> list[dict]:
    """PPO sizes and contact settings of the study's controllers (from the first controller of each architecture and
    training terrain)."""
    from hexnewton.config import from_yaml_text, iterations_for

    rows = []
    for tr in train_terrains:
        for arch in ARCHS:
            runs = sorted((study / "train" / tr).glob(f"{arch}_s*"))
            if not runs:
                continue
            path = runs[0] / "config.yaml"
            if not path.is_file():
                raise ConfigError(f"result file {path} is missing")
            cfg = from_yaml_text(path.read_text(), str(path))
            ppo = cfg.ppo
            batch = cfg.num_envs * ppo.num_steps_per_env
            rows.append(
                {
                    "train_terrain": tr,
                    "arch": arch,
                    "envs": cfg.num_envs,
                    "steps_per_env": ppo.num_steps_per_env,
                    "batch": batch,
                    "minibatches": ppo.num_mini_batches,
                    "minibatch": batch // ppo.num_mini_batches,
                    "epochs": ppo.num_learning_epochs,
                    "learning_rate": f"{ppo.learning_rate:g} {ppo.schedule}"
                    + (f" (KL {ppo.desired_kl:g})" if ppo.schedule == "adaptive" else ""),
                    "updates": iterations_for(cfg),
                    "contacts": cfg.env.solver.contacts,
                    "leg_contacts": cfg.env.solver.leg_contacts,
                    "urdf": cfg.env.urdf,
                    "off_terrain": cfg.env.off_terrain,
                }
            )
    return rows


ABLATION_CONDITIONS = (("flat", "flat"), ("rough_010", "flat"))
"""(evaluated on, trained on) of the factor ablation's table: its controllers train on flat ground."""


def variant_label(settings: dict, overrides: bool = False) -> str:
    """A study's name in tables and plots: its profile, the factors it took from the other profile, and with
    ``overrides`` the settings it overrode (the factor ablation's rows, e.g. the fragment length: ``num_envs=16,
    ppo.num_steps_per_env=64``)."""
    profile, swap = settings.get("profile", "scaled"), settings.get("swap", [])
    label = f"{profile} profile"
    if swap:
        label += f", {', '.join(swap)} as in the {'scaled' if profile == 'paper' else 'paper'} one"
    overridden = training_overrides(settings.get("overrides") or []) if overrides else []
    return f"{label} with {', '.join(overridden)}" if overridden else label


def ablation_rows(studies: list[Path]) -> list[dict]:
    """Per study (the paper profile first, then its variants) and condition of ABLATION_CONDITIONS that it
    evaluated: the decentralized-minus-centralized difference with its bootstrap 95 % interval and Welch p, and for
    a variant how far it moves that difference from the first study's (``shift``, with its interval and p)."""
    rows, reference = [], {}
    for study in studies:
        meta_path = study / "study.json"
        if not meta_path.is_file():
            raise ConfigError(f"result file {meta_path} is missing; run scripts/study.py for {study} first")
        settings = json.loads(meta_path.read_text()).get("settings") or {}
        summary = read_csv(study / "summary.csv")
        for ev, tr in ABLATION_CONDITIONS:
            d, c = scores(summary, "decentralized", ev, tr), scores(summary, "centralized", ev, tr)
            if len(d) == 0 or len(c) == 0:
                continue
            if study == studies[0]:
                reference[ev, tr] = (d, c)
            shift = shift_of_difference(d, c, *reference[ev, tr]) if (ev, tr) in reference else {}
            rows.append(
                {
                    "study": str(study),
                    "label": variant_label(settings, overrides=True),
                    "swap": "+".join(settings.get("swap", [])),
                    "eval_terrain": ev,
                    "train_terrain": tr,
                    "decentralized_mean": float(np.mean(d)),
                    "centralized_mean": float(np.mean(c)),
                    **difference_of_means(d, c),
                    **(shift if study != studies[0] else {}),
                }
            )
    return rows


def ablation_reading(rows: list[dict]) -> list[str]:
    """One line per evaluation terrain and study: the difference's sign and whether its interval excludes 0, and for a
    variant whether its shift's interval does (the table's facts in words; no judgement beyond the intervals)."""
    lines = []
    for r in rows:
        clear = r["low"] > 0 or r["high"] < 0
        sign = "higher" if r["difference"] > 0 else "lower"
        text = (
            f"- on {r['eval_terrain']}, {r['label']}: the decentralized controllers score {abs(r['difference']):.1f} "
            f"{sign} than the centralized ({'the interval excludes 0' if clear else 'the interval includes 0'})"
        )
        if "shift" in r:
            moved = r["shift_low"] > 0 or r["shift_high"] < 0
            text += (
                f"; against the paper profile the difference moves by {r['shift']:+.1f} "
                f"({'beyond' if moved else 'within'} what resampling the controllers explains)"
            )
        lines.append(text + ".")
    return lines


def ablation_report(ablation: Path, baseline: Path, doc: Path) -> None:
    """The factor ablation: ``baseline`` (the paper-profile study) and every study directory in ``ablation``; writes
    <ablation>/ablation.csv, <ablation>/forest_<eval terrain>.png and ``doc`` (with <ablation>/NOTES.md, where there
    is one, at its end)."""
    import os

    from hexnewton.study.plots import plot_forest

    if not ablation.is_dir():
        raise ConfigError(f"ablation={ablation} is not a directory of studies (scripts/study.py out=<it>/<factor>)")
    variants = sorted(
        d for d in ablation.iterdir() if (d / "study.json").is_file() and d.resolve() != baseline.resolve()
    )
    pending = [d for d in variants if not (d / "summary.csv").is_file()]  # trained, not yet evaluated
    rows = ablation_rows([baseline, *[d for d in variants if d not in pending]])
    if not rows:
        raise ConfigError(f"no study under {baseline} or {ablation} evaluated controllers trained on flat")
    with open(ablation / "ablation.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(dict.fromkeys(k for r in rows for k in r)), restval="")
        w.writeheader()
        w.writerows(rows)
    figures = []
    for ev, tr in ABLATION_CONDITIONS:
        mine = [r for r in rows if (r["eval_terrain"], r["train_terrain"]) == (ev, tr)]
        if mine:
            figures.append(f"forest_{ev}.png")
            plot_forest(
                mine,
                ablation / figures[-1],
                title=f"trained on {tr}, evaluated on {ev}",
                xlabel="decentralized − centralized mean score\n(95 % bootstrap interval)",
            )
    studies = dict.fromkeys((Path(r["study"]), r["label"]) for r in rows)  # each once, in the table's order
    panels = [
        (label, learning_curves(study, "flat"))
        for study, label in studies
        if all(progress_files(study, "flat", a) for a in ARCHS)
    ]  # a study that trained nothing of its own (the evaluation factor) has no curves
    if panels:
        figures.append("learning_curves_flat.png")
        plot_ablation_curves(panels, ablation / figures[-1])
    rel = Path(os.path.relpath(ablation, doc.parent))
    lines = [
        "# Which factor decides: the ablation of the paper profile",
        "",
        f"*Generated by `scripts/report.py ablation={ablation} baseline={baseline}"
        + ("" if doc == ablation / "REPORT.md" else f" doc={Path(os.path.relpath(doc))}")
        + "`; edit the generator, not this file.*",
        "",
        "Each row is a study of controllers trained on flat ground: the paper profile, or the paper profile with "
        "one factor (hexnewton.study.profiles.FACTORS) set as in the scaled profile. The difference is the "
        "decentralized minus the centralized mean score, with a 95 % bootstrap interval (each architecture's "
        "controllers resampled on their own, percentile method) and the two-tailed Welch p. The shift is how far "
        "a variant moves that difference from the paper profile's (the four groups resampled each on its own; p of "
        "a normal approximation with Welch standard errors).",
        "",
        "| evaluated on | study | controllers per architecture | decentralized | centralized | difference "
        "| 95 % interval | Welch p | shift from the paper profile | 95 % interval | p |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        shift = (
            f"| {r['shift']:+.1f} | [{r['shift_low']:+.1f}, {r['shift_high']:+.1f}] | {r['shift_p']:.3g} |"
            if "shift" in r
            else "| | | |"
        )
        lines.append(
            f"| {r['eval_terrain']} | {r['label']} | {r['n_decentralized']} / {r['n_centralized']} "
            f"| {r['decentralized_mean']:.1f} | {r['centralized_mean']:.1f} | {r['difference']:+.1f} "
            f"| [{r['low']:+.1f}, {r['high']:+.1f}] | {r['welch_p']:.3g} {shift}"
        )
    if pending:
        names = ", ".join(f"`{d.name}`" for d in pending)
        lines += ["", f"Not in the table: {names}, whose controllers have no evaluation yet (no summary.csv)."]
    lines += ["", "## What the table says", ""] + ablation_reading(rows)
    if (ablation / "NOTES.md").is_file():
        lines += ["", "## Notes on these result files", "", (ablation / "NOTES.md").read_text().strip()]
    lines += ["", "## Figures", ""] + [f"![{f}]({rel / f})" for f in figures] + [""]
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text("\n".join(lines))
    print(f"ablation report: {ablation / 'ablation.csv'}, {', '.join(figures)}, {doc}")


def beside_studies(dirs: list[str], settings: dict) -> list[tuple[str, dict, Path]]:
    """Other studies whose Table II goes beside a study's (the scaled profile beside the paper's, the paper profile at
    another fragment length): per study its label, its Table II rows by (evaluated on, trained on) and its directory.
    A label that would be the study's own or another's (two paper-profile studies) names the overridden settings."""
    metas = []
    for other in map(Path, dirs):
        other_meta = other / "study.json"
        if not other_meta.is_file():
            raise ConfigError(f"beside={other}: result file {other_meta} is missing")
        metas.append((other, json.loads(other_meta.read_text()).get("settings") or {}))
    plain = [variant_label(s) for _, s in metas]
    taken = [variant_label(settings), *plain]
    beside = []
    for (other, other_settings), label in zip(metas, plain):
        if taken.count(label) > 1:
            label = variant_label(other_settings, overrides=True)
        rows = architecture_table(read_csv(other / "summary.csv"))
        beside.append((label, {(r["eval_terrain"], r["train_terrain"]): r for r in rows}, other))
    return beside


def main(argv: list[str]) -> int:
    args, _ = parse_options(argv, REPORT_OPTIONS)
    if args["ablation"]:
        ablation = Path(args["ablation"])
        ablation_report(ablation, Path(args["baseline"]), Path(args["doc"] or ablation / "REPORT.md"))
        return 0
    if not args["study"]:
        raise ConfigError("study=<study directory> (or ablation=<directory>) is required")
    study = Path(args["study"])
    args["doc"] = args["doc"] or str(study / "REPORT.md")
    summary = read_csv(study / "summary.csv")
    meta_path = study / "study.json"
    if not meta_path.is_file():
        raise ConfigError(f"result file {meta_path} is missing; run scripts/study.py first")
    meta = json.loads(meta_path.read_text())
    falls_unknown = falls_unrecorded(study, summary, meta.get("settings") or {})
    check_both_architectures(study, summary)
    eval_terrains, train_terrains = summary_terrains(summary)
    table = architecture_table(summary)
    beside = beside_studies(args["beside"].split(",") if args["beside"] else [], meta.get("settings") or {})
    with open(study / "table2.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(table[0].keys()))
        w.writeheader()
        w.writerows(table)
    setup = ppo_setup(study, train_terrains)
    markers, figures = {}, []
    for tr in train_terrains:
        curves = learning_curves(study, tr)
        budget = next((float(r["batch"] * r["updates"]) for r in setup if r["train_terrain"] == tr), None)
        markers[tr] = learning_curve_marker(curves["decentralized"][1], curves["centralized"][1], budget=budget)
        plot_curves(tr, curves, markers[tr], study / f"learning_curves_{tr}.png")
        figures.append(f"learning_curves_{tr}.png")
    plot_violins(summary, study / "violins.png")
    figures.append("violins.png")
    (study / "stats.json").write_text(
        json.dumps({"table2": table, "learning_curve_markers": markers}, indent=1, default=float)
    )
    doc = Path(args["doc"])
    doc.parent.mkdir(parents=True, exist_ok=True)
    ends = episode_ends(summary, falls_unknown)
    doc.write_text(render_markdown(study, doc, meta, table, markers, figures, setup, ends, beside))
    print(f"report: {study / 'table2.csv'}, {', '.join(figures)}, {doc}")
    return 0


def fmt(mean: float, std: float) -> str:
    return f"{mean:.2f} ± {std:.2f}"


def discussion(table: list[dict], markers: dict, alpha: float = 0.05) -> list[str]:
    """The relations the paper reports, ours beside its: significant differences, which architecture scores higher and
    spreads less, what uneven ground costs, and how fast the decentralized curve catches up."""
    papers = [
        (row, PAPER[(row["eval_terrain"], row["train_terrain"])])
        for row in table
        if (row["eval_terrain"], row["train_terrain"]) in PAPER
    ]
    ours_sig = [f"{r['eval_terrain']}/{r['train_terrain']}" for r in table if r["welch_p"] <= alpha]
    paper_sig = [f"{r['eval_terrain']}/{r['train_terrain']}" for r, p in papers if p[4] <= alpha]
    higher = sum(r["decentralized_mean"] > r["centralized_mean"] for r in table)
    narrower = sum(r["decentralized_std"] < r["centralized_std"] for r in table)
    lines = [
        f"- Significance (Welch p ≤ {alpha}, evaluated on / trained on): here {len(ours_sig)} of {len(table)} "
        "conditions "
        f"({', '.join(ours_sig) or 'none'}); the paper {len(paper_sig)} of {len(papers)} "
        f"({', '.join(paper_sig) or 'none'}).",
        f"- Which scores higher: the decentralized mean in {higher} of {len(table)} conditions here; in the paper in "
        f"{sum(p[0] > p[2] for _, p in papers)} of {len(papers)}.",
        f"- Spread over seeds: the decentralized scores have the smaller std in {narrower} of {len(table)} conditions "
        f"here; in the paper in {sum(p[1] < p[3] for _, p in papers)} of {len(papers)}.",
    ]
    by_condition = {(r["eval_terrain"], r["train_terrain"]): r for r in table}
    for trained in sorted({tr for _, tr in by_condition}):
        flat, rough = by_condition.get(("flat", trained)), by_condition.get(("rough_010", trained))
        paper_flat, paper_rough = PAPER.get(("flat", trained)), PAPER.get(("rough_010", trained))
        if flat is None or rough is None:
            continue
        ours = ", ".join(
            f"{arch} {rough[f'{arch}_mean'] / flat[f'{arch}_mean'] - 1:+.0%}"
            for arch in ("decentralized", "centralized")
        )
        paper = (
            ""
            if paper_flat is None or paper_rough is None
            else f"; the paper: decentralized {paper_rough[0] / paper_flat[0] - 1:+.0%}, centralized "
            f"{paper_rough[2] / paper_flat[2] - 1:+.0%}"
        )
        lines.append(
            f"- What the 0.10 m height map costs controllers trained on {trained} (mean score on rough_010 against "
            f"flat): {ours}{paper}."
        )
    for trained, m in markers.items():
        if m and m.get("fraction") is not None:
            lines.append(
                f"- Learning speed, trained on {trained}: the decentralized mean reaches the centralized final mean at "
                f"{m['fraction']:.0%} of training here, at {PAPER_REACHED[0] / PAPER_REACHED[1]:.0%} in the paper."
            )
    return lines


def render_markdown(
    study: Path,
    doc: Path,
    meta: dict,
    table: list[dict],
    markers: dict,
    figures: list[str],
    setup: list[dict],
    ends: list[dict],
    beside: list[tuple[str, dict, Path]] = (),
) -> str:
    """The markdown report; ``beside``: other studies' labels, Table II rows by (evaluated on, trained on) and
    directories (:func:`beside_studies`), whose columns and figures go beside this one's. The study directory's
    NOTES.md, where there is one (what its result files lack, how to read them), comes after the settings, as it is."""
    import os

    rel = Path(os.path.relpath(study, doc.parent))
    calls = meta.get("calls", [])
    seconds = [
        {k: v for k, v in call.items() if k.endswith("_s") and k != "call_wall_s" and isinstance(v, (int, float))}
        for call in calls
    ]
    # a call's wall-clock time with its imports and start-up (call_wall_s, in the study.json files that have it), else
    # its phases' sum
    total = sum(call.get("call_wall_s", sum(phases.values())) for call, phases in zip(calls, seconds))
    train = sum(v for call in seconds for k, v in call.items() if k.startswith("train"))
    evaluation = sum(call.get("eval_s", 0) for call in seconds)
    devices = sorted({call.get("device", meta.get("device")) for call in calls}) or [meta.get("device")]
    lines = [
        "# Reproduction of Schilling et al. (2020)",
        "",
        f"*Generated by `scripts/report.py` from the result files in `{study}`; edit the generator, not this file.*",
        "",
        f"Device: {', '.join(map(str, devices))}. Wall-clock time of the study: {total:.0f} s over {len(calls)} "
        "call(s) "
        f"(whole calls, start-up included; of it train {train:.0f} s, evaluation {evaluation:.0f} s). "
        f"Settings: `{json.dumps(meta.get('settings'))}`.",
        "",
    ]
    if (study / "NOTES.md").is_file():
        lines += ["## Notes on these result files", "", (study / "NOTES.md").read_text().strip(), ""]
    lines += [
        "## Time per phase",
        "",
        "| call | device | phase | wall-clock [s] |",
        "|---|---|---|---|",
    ]
    for i, (call, phases) in enumerate(zip(calls, seconds), start=1):
        device = call.get("device", meta.get("device"))
        lines += [f"| {i} | {device} | {PHASE_NAMES.get(k, k)} | {v:.1f} |" for k, v in phases.items()]
        if "call_wall_s" in call:
            lines.append(f"| {i} | {device} | whole call (start-up included) | {call['call_wall_s']:.1f} |")
    same_regime = all(row["batch"] == PAPER_PPO["batch"] and row["updates"] == PAPER_PPO["updates"] for row in setup)
    lines += [
        "",
        "## PPO set-up against the paper's",
        "",
        (
            "The paper's regime: 1024 samples per update and 5000 updates (from several envs instead of one)."
            if same_regime
            else "Same sample budget per controller; the batch per update is larger (many envs instead of one), so "
            "there are fewer, larger updates."
        ),
        "",
        "| controllers | envs | steps per env and update | batch | minibatches | minibatch | epochs | learning rate "
        "| updates |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    keys = ("envs", "steps_per_env", "batch", "minibatches", "minibatch", "epochs", "learning_rate", "updates")
    for row in setup:
        lines.append(
            f"| {row['arch']}, trained on {row['train_terrain']} | " + " | ".join(str(row[k]) for k in keys) + " |"
        )
    lines.append("| the paper (baselines ppo2) | " + " | ".join(str(PAPER_PPO[k]) for k in keys) + " |")
    if (meta.get("settings") or {}).get("batched_updates"):
        lines += [
            "",
            "Learners of one architecture acted and were updated as one batched computation (`batched_updates=true`): "
            "the same PPO per learner, with each learner's action noise drawn from its group's random stream.",
        ]
    if "ppo.cuda_graph_update=true" in ((meta.get("settings") or {}).get("overrides") or []):
        lines += [
            "",
            "The batched update ran as one captured CUDA graph per iteration (`ppo.cuda_graph_update=true`): the "
            "same computation, launched at once instead of kernel by kernel.",
        ]
    lines += [
        "",
        "## Table II: mean ± std of the controllers' scores (mean return over the evaluation episodes)",
        "",
        "| evaluated on | trained on | decentralized | centralized | Welch p | Cohen's d | top-10 rank-sum p "
        "| paper: decentralized | paper: centralized | paper p |"
        + "".join(f" {label}: decentralized | {label}: centralized | {label}: Welch p |" for label, _, _ in beside),
        "|---|---|---|---|---|---|---|---|---|---|" + "---|---|---|" * len(beside),
    ]
    for row in table:
        paper = PAPER.get((row["eval_terrain"], row["train_terrain"]))
        p_cols = f"{fmt(paper[0], paper[1])} | {fmt(paper[2], paper[3])} | {paper[4]:.3f}" if paper else "– | – | –"
        others = [rows.get((row["eval_terrain"], row["train_terrain"])) for _, rows, _ in beside]
        b_cols = "".join(
            " – | – | – |"
            if other is None
            else f" {fmt(other['decentralized_mean'], other['decentralized_std'])} | "
            f"{fmt(other['centralized_mean'], other['centralized_std'])} | {other['welch_p']:.3g} |"
            for other in others
        )
        lines.append(
            f"| {row['eval_terrain']} | {row['train_terrain']} | "
            f"{fmt(row['decentralized_mean'], row['decentralized_std'])} "
            f"| {fmt(row['centralized_mean'], row['centralized_std'])} | {row['welch_p']:.3g} | {row['cohens_d']:.2f} "
            f"| {row['top10_ranksum_p']:.3g} | {p_cols} |{b_cols}"
        )
    lines += [
        "",
        "## How the evaluation episodes ended",
        "",
        "Counts over all controllers of a kind; an episode that reaches the time limit is a time-out, "
        + (
            "one whose robot walked past the height map's edge (onto the catch plane, earning nothing from then on, "
            "`env.off_terrain=no_progress`) is off the terrain"
            if any(row["off_terrain"] == "no_progress" for row in setup)
            else "one whose robot comes within 0.5 m of the height map's edge is off the terrain"
        )
        + f" (both are truncations, not failures); a fall: {FALL_MEASURES['falls']}, and a flip: "
        f"{FALL_MEASURES['flips']}, each whether or not that ended the episode; a guarded reset is a step "
        "the simulator's guard caught (a state not finite, or the body faster than `env.max_lin_speed` / "
        "`env.max_ang_speed`): its episode ends there with the return it had, its distance unknown and counted as 0. "
        "A dash: not recorded (evaluation files written before that count was; falls counted from how the episodes "
        "ended alone, where the episodes go on after a fall).",
        "",
        "| evaluated on | trained on | controllers | episodes | "
        + " | ".join(h for _, h in END_COLUMNS)
        + " | mean distance [m] |",
        "|---|---|---|---|" + "---|" * len(END_COLUMNS) + "---|",
    ]
    for row in ends:
        counts = " | ".join("–" if row[k] is None else str(row[k]) for k, _ in END_COLUMNS)
        lines.append(
            f"| {row['eval_terrain']} | {row['train_terrain']} | {row['arch']} | {row['episodes']} | {counts} "
            f"| {row['mean_distance']:.1f} |"
        )
    lines += [
        "",
        f"Paper: top-10 rank-sum p = {PAPER_TOP10_P} and effect size {PAPER_EFFECT} on flat/flat.",
        "",
        "## Learning speed",
        "",
    ]
    for tr, m in markers.items():
        if m and m.get("env_steps") is not None:
            lines.append(
                f"- trained on {tr}: the decentralized mean reaches the centralized final mean "
                f"({m['centralized_final']:.1f}) "
                f"at {m['env_steps']:,.0f} env steps ({m['fraction']:.0%} of training); the paper: epoch "
                f"{PAPER_REACHED[0]} of {PAPER_REACHED[1]} ({PAPER_REACHED[0] / PAPER_REACHED[1]:.0%})."
            )
        else:
            lines.append(f"- trained on {tr}: the decentralized mean curve does not reach the centralized final mean.")
        if m and m.get("budget") and m["curve_end"] < 0.999 * m["budget"]:
            lines.append(
                f"  Its learning curves end at {m['curve_end']:,.0f} of the {m['budget']:,.0f} env steps each "
                "controller trained: the progress rows after that are missing, so the centralized final mean is that "
                "of the curves' end."
            )
    lines += ["", "## Figures", ""] + [f"![{f}]({rel / f})" for f in figures]
    for label, _, other in beside:
        other_rel = Path(os.path.relpath(other, doc.parent))
        other_figures = sorted(p.name for p in other.glob("*.png"))
        if other_figures:
            whole = other / "REPORT.md"
            lines += [
                "",
                f"The figures of `{other}`, the {label}"
                + (f" (its whole report: [{whole}]({other_rel / 'REPORT.md'}))" if whole.is_file() else "")
                + ":",
                "",
            ]
            lines += [f"![{label}: {f}]({other_rel / f})" for f in other_figures]
    lines += ["", "## Where we agree and differ", ""] + discussion(table, markers) + [""]
    for row in table:
        paper = PAPER.get((row["eval_terrain"], row["train_terrain"]))
        better = row["decentralized_mean"] > row["centralized_mean"]
        agree = paper is None or better == (paper[0] > paper[2])
        lines.append(
            f"- eval {row['eval_terrain']} / train {row['train_terrain']}: decentralized is "
            f"{'higher' if better else 'lower'} ({row['decentralized_mean'] - row['centralized_mean']:+.1f}, p = "
            f"{row['welch_p']:.3g})"
            + ("" if paper is None else f"; the paper's direction {'agrees' if agree else 'differs'}.")
        )
    contacts = "; ".join(dict.fromkeys(contacts_used(row["contacts"], row["leg_contacts"]) for row in setup))
    lines += [
        "",
        "Absolute returns depend on the simulator and robot model (here Newton + MuJoCo Warp with "
        f"{' and '.join(f'`{u}`' for u in dict.fromkeys(row['urdf'] for row in setup))}, {contacts}, batched PPO) "
        "and are not expected to match; the relations are what is compared.",
    ]
    return "\n".join(lines) + "\n"


def contacts_used(contacts: str, leg_contacts: str) -> str:
    """Who found a controller's contacts, from its ``env.solver.contacts`` and ``env.solver.leg_contacts`` (README,
    "Contacts on height fields")."""
    if contacts != "auto":
        return f"contacts found by {contacts} on every terrain (`env.solver.contacts={contacts}`)"
    if leg_contacts == "closed_form":
        return (
            "MuJoCo Warp's contacts on the plane; on the height fields this project's closed-form leg contacts and "
            "Newton's collision pipeline for the boxes (`env.solver.contacts=auto`, "
            "`env.solver.leg_contacts=closed_form`)"
        )
    return (
        "MuJoCo Warp's contacts on the plane, Newton's collision pipeline on the height fields "
        "(`env.solver.contacts=auto`, `env.solver.leg_contacts=newton`)"
    )
