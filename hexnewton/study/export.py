"""A study's result files copied into a directory meant for git (such as results/study): small files only, each
controller's newest checkpoint with the actor alone and its progress.csv cut to the rows its learning curve needs
(``scripts/export_study.py`` is its command line)."""

from __future__ import annotations

import csv
import math
import shutil
from pathlib import Path

from hexnewton.cli import parse_options
from hexnewton.config import from_yaml_text, iterations_for
from hexnewton.errors import ConfigError
from hexnewton.rl.checkpoints import checkpoints_in, save_actor_only
from hexnewton.study.options import EXPORT_OPTIONS

CONTROLLER_FILES = ("progress.csv", "config.yaml")


def short_number(text: str) -> str:
    """A progress cell as written to git: a decimal fraction to 6 significant digits, anything else (counts, env
    steps, empty cells) as it is."""
    if not any(c in text for c in ".eE"):
        return text
    try:
        return f"{float(text):.6g}"
    except ValueError:
        return text


def is_thinned(iterations: list[int]) -> bool:
    """Whether a progress file's ``iterations`` are those of a thinned file: most rows more than one iteration after
    the row before (a few gaps alone are rows a resumed run lost)."""
    steps = [b - a for a, b in zip(iterations, iterations[1:])]
    return sum(step > 1 for step in steps) > len(steps) / 2


def thin_progress(src: Path, dst: Path, max_rows: int) -> int:
    """Copy ``src`` (a progress.csv) to ``dst`` keeping, where it has more than ``max_rows`` rows, the first and last
    rows, every row in which episodes ended (the learning curve's points) and every k-th iteration besides (timings,
    losses), k such that those are at most ``max_rows``; where episodes ended in more than ``max_rows`` rows, every
    k-th row alone (at most ``max_rows`` + 2 in all). A file thinned already (most of its rows not the iteration
    after the row before) is copied as it is; a resumed run's file that lacks a few iterations (rows lost between
    the checkpoint it resumed from and the one before) is thinned. Fractions to 6 significant digits. ``max_rows``
    0 keeps every row as it is. The rows kept."""
    if max_rows == 0:
        shutil.copy2(src, dst)
        return sum(1 for _ in open(src)) - 1
    with open(src, newline="") as f:
        reader = csv.DictReader(f)
        fields, rows = reader.fieldnames, list(reader)
    if "iteration" in fields and is_thinned([int(r["iteration"]) for r in rows]):
        shutil.copy2(src, dst)  # an exported study exported again keeps what the first export kept
        return len(rows)
    every = max(1, math.ceil(len(rows) / max_rows))
    # a run whose episodes end in most iterations (terminations on) keeps every k-th row alike, curve points included
    curve_points = sum(1 for r in rows if float(r.get("episodes") or 0) > 0) <= max_rows
    kept = [
        r
        for i, r in enumerate(rows)
        if i in (0, len(rows) - 1) or (i + 1) % every == 0 or (curve_points and float(r.get("episodes") or 0) > 0)
    ]
    with open(dst, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows({k: short_number(v or "") for k, v in r.items()} for r in kept)
    return len(kept)


def is_finished(run: Path) -> bool:
    """Whether the controller trained in ``run`` has its final checkpoint (as many iterations as its config asks)."""
    config = run / "config.yaml"
    if not config.is_file():
        return False
    return (run / f"model_{iterations_for(from_yaml_text(config.read_text(), str(config)))}.pt").is_file()


def export_study(src: Path, dst: Path, finished_only: bool = False, progress_rows: int = 500) -> dict[str, int]:
    """Copy the small result files of the study in ``src`` to ``dst`` (with ``finished_only``: of its finished
    controllers only; progress files as ``thin_progress`` keeps them); counts of what was copied."""
    if not (src / "study.json").is_file():
        raise ConfigError(f"'{src}' is not a study directory: it has no study.json (scripts/study.py writes one)")
    counts = {"files": 0, "controllers": 0}
    dst.mkdir(parents=True, exist_ok=True)
    for name in ("study.json", "summary.csv"):
        if (src / name).is_file():
            shutil.copy2(src / name, dst / name)
            counts["files"] += 1
    for path in sorted((src / "eval").glob("*")) if (src / "eval").is_dir() else []:
        if path.suffix in (".csv", ".json"):
            (dst / "eval").mkdir(exist_ok=True)
            shutil.copy2(path, dst / "eval" / path.name)
            counts["files"] += 1
    for run in sorted(p for p in (src / "train").glob("*/*") if p.is_dir()):
        if finished_only and not is_finished(run):
            continue
        target = dst / run.relative_to(src)
        target.mkdir(parents=True, exist_ok=True)
        for name in CONTROLLER_FILES:
            if (run / name).is_file():
                if name == "progress.csv":
                    thin_progress(run / name, target / name, progress_rows)
                else:
                    shutil.copy2(run / name, target / name)
                counts["files"] += 1
        newest = checkpoints_in(run)
        if newest:
            for old in checkpoints_in(target):  # one checkpoint per controller in dst, the newest
                old.unlink()
            save_actor_only(newest[0], target / newest[0].name)
            counts["controllers"] += 1
    return counts


def main(argv: list[str]) -> int:
    args, _ = parse_options(argv, EXPORT_OPTIONS)
    src, dst = Path(args["src"]), Path(args["dst"])
    counts = export_study(src, dst, args["finished_only"], args["progress_rows"])
    print(
        f"exported {counts['controllers']} controllers (actor-only checkpoints) and {counts['files']} result files "
        f"from {src} to {dst}"
    )
    return 0
