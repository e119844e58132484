"""Copy a study's result files into a directory meant for git (such as results/study): small files only.

    python scripts/export_study.py src=/tmp/hx/study dst=results/study
    python scripts/report.py study=results/study doc=docs/REPRODUCTION.md

Copies study.json, summary.csv, every evaluation CSV/JSON under eval/, and for each controller under
train/<terrain>/<name>/ its progress.csv, config.yaml and its newest checkpoint with the actor alone
(``hexnewton.rl.checkpoints.save_actor_only``: enough to play, evaluate and report, about a fifth of the size).
TensorBoard events and older checkpoints stay behind. Files already in ``dst`` are replaced; a checkpoint that
does not load is named and stops the export.

    python scripts/export_study.py src=/tmp/hx/study dst=/tmp/part finished_only=true

exports an unfinished study's finished parts: the controllers whose final checkpoint exists (the iterations their
config.yaml asks for) and the evaluation files, so what a GPU call finished can be committed and kept even if the
rest is lost with the machine (a controller still training is left out: its actor alone could not resume it).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import help_if_asked, run_cli  # noqa: E402
from hexnewton.study.options import EXPORT_OPTIONS  # noqa: E402

help_if_asked(__name__, __doc__, EXPORT_OPTIONS)

from hexnewton.study import export  # noqa: E402

if __name__ == "__main__":
    run_cli(export.main, EXPORT_OPTIONS)
