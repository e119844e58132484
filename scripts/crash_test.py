"""Crash safety, measured: SIGKILL training (often mid-checkpoint) and evaluation at random moments, then check what
a user would rely on.

    python scripts/crash_test.py kills=50 out=benchmarks/results/cpu/crash_test.json

Each trial starts ``scripts/train.py`` on a tiny CPU run (4 envs x 4 steps: 16 env steps per iteration; a checkpoint
every iteration, so kills often land in a write) or, every ``eval_every``-th trial, ``scripts/evaluate.py`` on the
newest checkpoint, and kills it with SIGKILL at a random moment after it has started working. After each kill: every
``model_*.pt`` must load, no evaluation CSV may be partial, and the next trial's resume must continue at the iteration
after the newest checkpoint with the env-step count that checkpoint holds. Writes one JSON record (counts and every
trial) and prints a line per trial.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import help_if_asked, run_cli  # noqa: E402
from hexnewton.rl.options import CRASH_TEST_OPTIONS  # noqa: E402

help_if_asked(__name__, __doc__, CRASH_TEST_OPTIONS)

from hexnewton.rl import crash_test  # noqa: E402

if __name__ == "__main__":
    run_cli(crash_test.main, CRASH_TEST_OPTIONS)
