"""A study's result files copied into a directory meant for git (such as results/study): small files only, each
controller's newest checkpoint with the actor alone (``scripts/export_study.py`` is its command line)."""

from __future__ import annotations

import shutil
from pathlib import Path

from hexnewton.cli import parse_options
from hexnewton.config import from_yaml_text, iterations_for
from hexnewton.errors import ConfigError
from hexnewton.rl.checkpoints import checkpoints_in, save_actor_only
from hexnewton.study.options import EXPORT_OPTIONS

CONTROLLER_FILES = ("progress.csv", "config.yaml")


def is_finished(run: Path) -> bool:
    """Whether the controller trained in ``run`` has its final checkpoint (as many iterations as its config asks)."""
    config = run / "config.yaml"
    if not config.is_file():
        return False
    return (run / f"model_{iterations_for(from_yaml_text(config.read_text(), str(config)))}.pt").is_file()


def export_study(src: Path, dst: Path, finished_only: bool = False) -> dict[str, int]:
    """Copy the small result files of the study in ``src`` to ``dst`` (with ``finished_only``: of its finished
    controllers only); counts of what was copied."""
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
    counts = export_study(src, dst, args["finished_only"])
    print(
        f"exported {counts['controllers']} controllers (actor-only checkpoints) and {counts['files']} result files "
        f"from {src} to {dst}"
    )
    return 0
