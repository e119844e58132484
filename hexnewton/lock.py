"""The dependency lock: ``requirements.lock`` written anew from the newest versions ``pyproject.toml`` allows, or
the tests run against them (``scripts/lock_dependencies.py`` is its command line)."""

from __future__ import annotations

import datetime
import platform
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from hexnewton.cli import Option, parse_options
from hexnewton.errors import ConfigError
from hexnewton.robot import REPO_ROOT

LOCK_OPTIONS = [
    Option(
        "check",
        bool,
        False,
        'run the tests (-m "not slow") against the newest allowed versions; the lock is not written',
    ),
    Option(
        "keep", str, None, "build the environment in this folder (a new one) and keep it, instead of a temporary one"
    ),
]


LOCK = REPO_ROOT / "requirements.lock"


TORCH = "torch==2.13.0"  # installed first: this version's CPU build lies on the development machines' disk


def run(command: list[str], **kwargs) -> subprocess.CompletedProcess:
    print("$ " + " ".join(command), flush=True)
    return subprocess.run(command, check=True, **kwargs)


def fresh_environment(where: Path, constraints: Path | None = None) -> Path:
    """A new virtual environment in ``where`` with torch and the project (editable, with its ``dev`` extra); its
    python."""
    run([sys.executable, "-m", "venv", str(where)])
    python = where / "bin" / "python"
    run([str(python), "-m", "pip", "install", "-q", "--upgrade", "pip"])
    run([str(python), "-m", "pip", "install", "-q", TORCH])
    extra = ["-c", str(constraints)] if constraints else []
    run([str(python), "-m", "pip", "install", "-q", *extra, "-e", f"{REPO_ROOT}[dev]"])
    return python


def frozen(python: Path) -> dict[str, str]:
    """name -> version of every installed distribution but the project; local labels dropped (``2.13.0+cpu`` is
    pinned as ``2.13.0``, which the CPU and the CUDA builds both satisfy)."""
    out = subprocess.run(
        [str(python), "-m", "pip", "freeze", "--exclude-editable"], check=True, capture_output=True, text=True
    ).stdout
    pins = {}
    for line in out.splitlines():
        match = re.fullmatch(r"([A-Za-z0-9_.\-]+)==([^+\s]+)(\+\S+)?", line.strip())
        if match:
            pins[match.group(1)] = match.group(2)
    return pins


def read_lock(path: Path = LOCK) -> dict[str, str]:
    pins = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            pins[name] = version
    return pins


def lock_text(pins: dict[str, str]) -> str:
    today = datetime.date.today().isoformat()
    header = (
        "# Every package a fresh install of hexnewton gets, pinned: the README's commands and .ci/run install with\n"
        "# `pip install -c requirements.lock ...`. pyproject.toml holds the supported ranges.\n"
        f"# Resolved on {today} with Python {platform.python_version()} ({sys.platform}, {platform.machine()}) by\n"
        "# `python scripts/lock_dependencies.py` (run it again to refresh; `check=true` tests the newest versions\n"
        "# first).\n"
    )
    return header + "".join(f"{name}=={pins[name]}\n" for name in sorted(pins, key=str.lower))


def differences(old: dict[str, str], new: dict[str, str]) -> list[str]:
    lines = []
    for name in sorted(set(old) | set(new), key=str.lower):
        if old.get(name) != new.get(name):
            lines.append(f"  {name}: {old.get(name, 'not in the lock')} -> {new.get(name, 'not installed')}")
    return lines


def main(argv: list[str]) -> int:
    args, _ = parse_options(argv, LOCK_OPTIONS)
    keep = Path(args["keep"]) if args["keep"] else None
    if keep is not None and keep.exists():
        raise ConfigError(f"keep={keep}: that path exists; name a new folder")
    with tempfile.TemporaryDirectory(prefix="hexnewton-lock-") as tmp:
        where = keep or Path(tmp) / "venv"
        python = fresh_environment(where)
        newest = frozen(python)
        had_lock = LOCK.is_file()
        changed = differences(read_lock(), newest) if had_lock else []
        if args["check"]:
            code = subprocess.run([str(python), "-m", "pytest", "-q", "-m", "not slow"], cwd=REPO_ROOT).returncode
            print("newest allowed versions against requirements.lock:")
            print("\n".join(changed) or "  the same versions")
            print(
                "tests passed with the newest versions"
                if code == 0
                else f"tests FAILED with the newest versions (pytest exit {code})"
            )
            return 0 if code == 0 else 1
        LOCK.write_text(lock_text(newest))
        print(f"wrote {LOCK} ({len(newest)} packages)")
        if had_lock:
            print("\n".join(changed) or "  no version changed")
    return 0
