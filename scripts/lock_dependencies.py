"""The dependency lock: ``requirements.lock`` pins every package the README's commands and ``.ci/run`` install.

    python scripts/lock_dependencies.py            # write requirements.lock anew: the newest versions that the ranges
                                                   # in pyproject.toml allow, resolved in a fresh virtual environment
    python scripts/lock_dependencies.py check=true # run the tests (-m "not slow") against the newest versions allowed,
                                                   # without the lock, and say which versions differ from it

pyproject.toml keeps the supported ranges; the lock is what a fresh install gets (``pip install -c
requirements.lock -e .``), so the suite passes tomorrow as it does today. ``check=true`` shows drift before users meet
it: a new version that breaks a test fails there first, and the lock is refreshed once it passes.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import help_if_asked, run_cli  # noqa: E402
from hexnewton.lock import LOCK_OPTIONS  # noqa: E402

help_if_asked(__name__, __doc__, LOCK_OPTIONS)

from hexnewton import lock  # noqa: E402

if __name__ == "__main__":
    run_cli(lock.main, LOCK_OPTIONS)
