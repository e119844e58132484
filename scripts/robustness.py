"""How a study's controllers cope with perturbations: a grid of perturbation levels, every controller evaluated at each
(all controllers of a level side by side, from the same starts, as the study evaluates them); resumable.

    python scripts/robustness.py study=results/study out=results/robustness_scaled device=cuda
    python scripts/robustness.py study=results/study perturbations=failed_leg episodes=20 device=cpu
    python scripts/robustness.py report=results/robustness_scaled,results/robustness_graphs doc=docs/ROBUSTNESS.md

Perturbations (env.perturb; torque actions): weakness (every leg's torque scaled by 1, 0.75, 0.5, 0.35), failed_leg
(one leg limp from the start, each of legs 0-5), locked_leg (one leg's joints locked at their starting angles), delay
(actions applied 0, 1 or 2 control steps late), push (the body pushed horizontally by 0, 0.5, 1, 2 N·s in a random
direction every 2 s), obs_noise (Gaussian noise of std 0, 0.01, 0.02, 0.04 m on the observed segment positions), mass
(the body 1, 1.5, 2, 3 times as heavy), friction (1.5, 1, 0.5, 0.2), ground (flat, bumps of 2 and 4 cm, 4 cm steps, a
10 degree slope). A perturbation's levels are evaluated side by side in one simulator of at most envs_per_simulator
envs (each level's groups of envs with their own perturbation; the ground's levels one terrain at a time). Writes
<out>/eval/<perturbation>_<level>/<controller>_on_<terrain>.csv (per episode), <out>/summary.csv (per controller and
level) and <out>/robustness.json; report= writes <out>/levels.csv (mean score and 95 % interval per level and
architecture, falls, Welch p), <out>/robustness.png and the markdown report; several grids (report=<out>,<out>) make
one report, a part per grid. Another neighbour graph's controllers are compared with the centralized ones and with
the paper's ring.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import help_if_asked, run_cli  # noqa: E402
from hexnewton.study.options import ROBUSTNESS_OPTIONS  # noqa: E402

help_if_asked(__name__, __doc__, ROBUSTNESS_OPTIONS)

from hexnewton.study import robustness  # noqa: E402

if __name__ == "__main__":
    run_cli(robustness.main, ROBUSTNESS_OPTIONS)
