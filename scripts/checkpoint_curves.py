r"""Evaluate every checkpoint of some training runs the same way and plot the evaluations against env steps and
training time, one curve per run (what a controller does in the MuJoCo Warp environment, whichever trainer made it).

    python scripts/checkpoint_curves.py runs=logs/hexapod_flat/<ppo run>,logs/hexapod_flat/<shac run> \
        terrain=flat episodes=16 out=logs/ppo_vs_shac

Each checkpoint's episodes go to <out>/<run>/model_<N>_<terrain>.csv and .json (scripts/evaluate.py's, from the same
starts); one evaluated before is kept, so a call after more training evaluates only the new checkpoints.
<out>/evaluations.json puts each evaluation beside its env steps and training time (the run's collect_s + update_s
summed to that iteration); <out>/curves.png draws them. key=value config overrides apply to every evaluation.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import help_if_asked, run_cli  # noqa: E402
from hexnewton.study.options import CHECKPOINT_CURVE_OPTIONS  # noqa: E402

help_if_asked(__name__, __doc__, CHECKPOINT_CURVE_OPTIONS, overrides=True)

from hexnewton.study import checkpoint_curves  # noqa: E402

if __name__ == "__main__":
    run_cli(checkpoint_curves.main, CHECKPOINT_CURVE_OPTIONS)
