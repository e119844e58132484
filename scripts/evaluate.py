"""Evaluate a checkpoint as the paper did: N episodes (run in parallel), per-episode returns to CSV.

    python scripts/evaluate.py checkpoint=logs/hexapod_flat/<run>/model_208.pt terrain=rough_010 episodes=100
    python scripts/evaluate.py checkpoint=... terrain=flat episodes=100 device=cuda out=results/eval.csv

terrain= takes a named evaluation terrain (flat, rough_005, rough_010, rough_015, bumpy_2cm, bumpy_4cm:
tasks/eval_terrains.yaml) or any registered terrain, one of your own with env.terrain.module=<module or .py file that
registers it>; env.terrain.params.<name>=<value> sets its parameters. Prints mean, std, mean forward velocity [m/s],
distance [m] and falls; writes <run>/eval/<checkpoint>_<terrain>.csv and .json (or out=<file>.csv and the .json beside
it; for a run among the repository's committed results, logs/from_results/<its path>/eval/..., so that nothing git
tracks changes). An existing evaluation there is kept and the call refused before any work, unless replace=true; files
are replaced only once the new ones are complete. Episodes start from the default pose with every joint moved by up to
joint_noise [rad] (default 0.05), from seed=12345: the same starts for every controller.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import help_if_asked, run_cli  # noqa: E402
from hexnewton.evaluation.options import EVALUATE_OPTIONS  # noqa: E402

help_if_asked(__name__, __doc__, EVALUATE_OPTIONS, overrides=True)

from hexnewton.evaluation import evaluate  # noqa: E402

if __name__ == "__main__":
    run_cli(evaluate.main, EVALUATE_OPTIONS)
