"""Train a hexapod controller with PPO.

    python scripts/train.py task=hexapod_flat                    # the task file's sizes, on CUDA where there is one
    python scripts/train.py task=hexapod_flat device=cpu num_envs=16 max_iterations=3   # a short run on the CPU
    python scripts/train.py task=hexapod_rough arch=centralized seed=3 ppo.learning_rate=3e-4
    python scripts/train.py resume=logs/hexapod_flat/<run>        # continue the newest valid checkpoint
    python scripts/train.py task_file=my_task.yaml device=cpu     # a task file of your own, outside tasks/

Writes logs/<task>/<run>/: model_<iterations>.pt checkpoints, TensorBoard events, progress.csv and the
resolved config.yaml. Arguments are config keys (listed below; a task file in tasks/ sets many of them) and the
script's own options.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import help_if_asked, run_cli  # noqa: E402
from hexnewton.rl.options import TRAIN_OPTIONS  # noqa: E402

help_if_asked(__name__, __doc__, TRAIN_OPTIONS, config=True)

from hexnewton.rl import train  # noqa: E402

if __name__ == "__main__":
    run_cli(train.main, TRAIN_OPTIONS, config=True)
