r"""Statistics, figures and a markdown report from a study's result files (scripts/study.py).

    python scripts/report.py study=logs/study                          # writes logs/study/REPORT.md
    python scripts/report.py study=results/study_paper beside=results/study,results/study_paper_128x8 \
        doc=docs/REPRODUCTION.md
    python scripts/report.py ablation=results/ablation baseline=results/study_paper doc=docs/ABLATION.md

Reads only <study>/summary.csv, <study>/eval/*.csv, <study>/train/*/*/progress.csv and config.yaml and
<study>/study.json; a missing or unreadable file is an error that names it. Writes <study>/table2.csv,
<study>/stats.json, <study>/learning_curves.png, <study>/violins.png and the markdown report (doc=, by default
<study>/REPORT.md, or <ablation>/REPORT.md: the committed docs only when named).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import help_if_asked, run_cli  # noqa: E402
from hexnewton.study.options import REPORT_OPTIONS  # noqa: E402

help_if_asked(__name__, __doc__, REPORT_OPTIONS)

from hexnewton.study import report  # noqa: E402

if __name__ == "__main__":
    run_cli(report.main, REPORT_OPTIONS)
