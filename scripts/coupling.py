r"""How strongly the legs are coupled, through the body and through the controller: for each trained controller, the
6 x 7 matrix of how each leg's actions move each leg's stroke (its foot's backward travel relative to the base) and
the body's progress over a short horizon, by gradients through the differentiable robot, averaged over states from
the controller's own episodes (MuJoCo Warp, flat ground). Rows: the leg disturbed; columns: lf lm lr rf rm rr body.
Two matrices each: closed loop (the controller sees and answers the disturbance) and through the body alone.

    python scripts/coupling.py controllers=results/study/train/flat/centralized_s0/model_157.pt,\
results/study/train/flat/decentralized_s0/model_157.pt out=results/coupling

Writes <out>/coupling.json (the matrices, the card and the date) and <out>/coupling.png (a heat map each).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import help_if_asked, run_cli  # noqa: E402
from hexnewton.evaluation.options import COUPLING_OPTIONS  # noqa: E402

help_if_asked(__name__, __doc__, COUPLING_OPTIONS)

from hexnewton.evaluation import coupling  # noqa: E402

if __name__ == "__main__":
    run_cli(coupling.main, COUPLING_OPTIONS)
