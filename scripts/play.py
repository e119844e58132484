"""Run a trained controller, export the rollouts, a viewable animation, a gait diagram, and the policy.

    python scripts/play.py checkpoint=logs/hexapod_flat/<run>/model_208.pt
    python scripts/play.py checkpoint=... terrain=rough_010 episodes=4 steps=500 device=cpu
    python scripts/play.py checkpoint=... terrain=stairs plugins=my_terrains.py env.terrain.params.step_height=0.04

Writes into out= (default: the checkpoint's run directory; for a run among the repository's committed results,
logs/from_results/<its path>, so that nothing git tracks changes):
  rollouts/<checkpoint>_<terrain>.npz   per step: time, joint positions/velocities, body poses, foot contacts,
                                        actions, rewards, dones; plus joint, body and leg names
  rollouts/<checkpoint>_<terrain>.gif   the first robot, rendered headless, in real time
  rollouts/<checkpoint>_<terrain>_gait.png  the first robot's gait diagram: foot contacts over time, a row per leg
  rollouts/<checkpoint>_<terrain>.usda  all robots through Newton's USD viewer (open in usdview / Omniverse)
  exported/<checkpoint>_policy.pt, .onnx, _spec.json   TorchScript, ONNX (one file, any batch size; checked against
                                        TorchScript on a batch) and the observation/action spec (which names the
                                        checkpoint): one set per checkpoint, so playing another keeps these
terrain= takes a named evaluation terrain (tasks/eval_terrains.yaml) or any registered terrain, one of your own with
env.terrain.module=<module or .py file that registers it>; env.terrain.params.<name>=<value> sets its parameters.
Further dotted keys (env.episode_length=200) override the checkpoint's config.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import help_if_asked, run_cli  # noqa: E402
from hexnewton.evaluation.options import PLAY_OPTIONS  # noqa: E402

help_if_asked(__name__, __doc__, PLAY_OPTIONS, overrides=True)

from hexnewton.evaluation import play  # noqa: E402

if __name__ == "__main__":
    run_cli(play.main, PLAY_OPTIONS)
