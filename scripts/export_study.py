"""Copy a study's result files into a directory meant for git (such as results/study): small files only.

    python scripts/export_study.py src=/tmp/hx/study dst=results/study
    python scripts/report.py study=results/study doc=docs/REPRODUCTION.md

Copies study.json, summary.csv, every evaluation CSV/JSON under eval/, and for each controller under
train/<terrain>/<name>/ its progress.csv, config.yaml and its newest checkpoint with the actor alone
(``hexnewton.checkpoints.save_actor_only``: enough to play, evaluate and report, about a fifth of the size).
TensorBoard events and older checkpoints stay behind. Files already in ``dst`` are replaced; a checkpoint that
does not load is named and stops the export.

    python scripts/export_study.py src=/tmp/hx/study dst=/tmp/part finished_only=true

exports an unfinished study's finished parts: the controllers whose final checkpoint exists (the iterations their
config.yaml asks for) and the evaluation files, so what a GPU call finished can be committed and kept even if the
rest is lost with the machine (a controller still training is left out: its actor alone could not resume it).
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import Option, help_if_asked, parse_options, run_cli  # noqa: E402

OPTIONS = [
    Option("src", str, None, "the study directory to export from", required=True),
    Option("dst", str, None, "the directory to export into (for git)", required=True),
    Option("finished_only", bool, False, "export only the controllers that finished training"),
]
help_if_asked(__name__, __doc__, OPTIONS)

from hexnewton.checkpoints import checkpoints_in, save_actor_only  # noqa: E402
from hexnewton.config import from_yaml_text, iterations_for  # noqa: E402
from hexnewton.errors import ConfigError  # noqa: E402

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
    args, _ = parse_options(argv, OPTIONS)
    src, dst = Path(args["src"]), Path(args["dst"])
    counts = export_study(src, dst, args["finished_only"])
    print(f"exported {counts['controllers']} controllers (actor-only checkpoints) and {counts['files']} result files "
          f"from {src} to {dst}")
    return 0


if __name__ == "__main__":
    run_cli(main, OPTIONS)
