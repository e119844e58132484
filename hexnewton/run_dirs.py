"""Run directories: names that stay inside their root, one process per directory (an OS file lock), and files
written whole or not at all. Needs only the standard library."""

from __future__ import annotations

import csv
import fcntl
import io
import os
import re
from pathlib import Path

from hexnewton.errors import ConfigError

PLAIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*")
"""What a run name or a task name may be: one path component, no '..', not hidden."""
LOCK_NAME = ".run.lock"


def check_plain_name(value: str, what: str) -> str:
    """``value`` if it names a file or folder inside its root, else a ConfigError saying what is accepted."""
    if not PLAIN_NAME.fullmatch(str(value)) or ".." in str(value):
        raise ConfigError(
            f"{what} '{value}' is not a plain name (letters, digits and . _ + -, no '/' or '..'): "
            "it must stay inside its folder"
        )
    return str(value)


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to a temporary file beside ``path``, then rename it over ``path``: a kill leaves the old file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def remove_stale_temporaries(folder: Path) -> list[Path]:
    """Delete the temporary files of writes killed before their rename (``.<name>.tmp-<pid>`` of a process that is
    gone), returning them."""
    removed = []
    for tmp in Path(folder).glob(".*.tmp-*"):
        pid = tmp.name.rsplit("-", 1)[-1]
        if pid.isdigit() and int(pid) != os.getpid() and not Path(f"/proc/{pid}").exists():
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed


class RunLock:
    """Hold ``folder``'s lock for as long as this object lives (or until :meth:`unlock`): a second process asking
    for it is refused with the owner's pid. The lock is the OS's (``flock``), so a killed owner frees it."""

    def __init__(self, folder: Path, what: str = "run directory"):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / LOCK_NAME
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.pread(self.fd, 64, 0).decode(errors="replace").strip() or "unknown"
            os.close(self.fd)
            self.fd = None
            raise ConfigError(
                f"{what} '{self.folder}' is in use by another process (pid {owner}); wait for it to "
                "end or pick another name"
            ) from None
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, f"{os.getpid()}\n".encode(), 0)

    def unlock(self) -> None:
        if getattr(self, "fd", None) is not None:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None

    def __del__(self):
        self.unlock()


def truncate_progress(run_dir: Path, iterations: int) -> None:
    """Drop the progress.csv rows written after the checkpoint a resumed run restarts from (iteration
    ``iterations``), so that the iterations it trains again are not listed twice."""
    path = Path(run_dir) / "progress.csv"
    if not path.exists():
        return
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(rows[0].keys()), lineterminator="\r\n")
    writer.writeheader()
    writer.writerows(row for row in rows if int(row["iteration"]) <= iterations)
    atomic_write_text(path, out.getvalue())


COMMITTED_RESULTS = Path(__file__).resolve().parent.parent / "results"
"""The repository's committed results: play and evaluate never write into them by default."""


def outputs_beside(run_dir: Path) -> Path:
    """Where play and evaluate write a run's outputs by default: beside its checkpoints, unless the run is one of the
    repository's committed results, whose outputs go to ``logs/from_results/<the same path>`` instead (relative to
    the working directory), so that a default invocation changes nothing git tracks."""
    resolved = run_dir.resolve()
    if resolved.is_relative_to(COMMITTED_RESULTS):
        return Path("logs") / "from_results" / resolved.relative_to(COMMITTED_RESULTS)
    return run_dir
