"""Here, on the CPU machine, before using a GPU host: make what the GPU commands carry (tools/offline_gpu/README.md),
skipping what is already current.

    python tools/offline_gpu/prepare.py              # 12-19 min the first time, ~50 s when current
    python tools/offline_gpu/prepare.py force=true   # pack the site again even so
    python tools/offline_gpu/prepare.py phases=paper_fragment   # leaving out the results that phase does not read

1. The site parts ``.gpu/x1``, ``.gpu/x2``, ``.gpu/x3``: ``tools/offline_gpu/pack_wheels.sh`` (the wheels of the
   versions installed here), then ``tools/offline_gpu/build_site.sh``. Skipped when ``.gpu/versions.json`` says
   they were packed from the versions installed now by the ``build_site.sh`` of now.
2. The CUDA kernel cache ``.gpu/warp_cache`` (``tools/offline_gpu/precompile.py``; seconds when Warp's cache here holds
   the kernels already), with the binaries of the cache a GPU brought back if ``.gpu/warp_cache_from_gpu/`` holds
   one (a ``phases.sh wait``'s ``warp_cache.tgz.part-*``: what the GPU compiled that the CPU cannot).
3. What each call carries: the site tarball cut into ``.gpu/call1 .. callN``, each small enough to travel beside the
   working tree (which every call carries, and which grows with committed results), the last call with ``.gpu/x3``
   and ``.gpu/warp_cache``; the plan is printed, call by call.
4. ``.gpu/policy_kit``: the pure-Python packages that run the policies and the PPO update without the simulator, for
   one short call (POLICY_KIT_COMMAND) when there is no time for the site's calls.

``pack-wheels.sh`` empties ``.gpu/`` first (``rm -rf .gpu``): anything else kept there (files brought back from a
GPU, resume checkpoints) is moved to ``.gpu_kept/`` for the packing and back after it. (A checkout once had
kept a complete ``.gpu/``, and packing again without looking deleted it.)
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

TOOLS = Path(__file__).resolve().parent
REPO = TOOLS.parent.parent
sys.path.insert(0, str(REPO))

from hexnewton.cli import Option, parse_options, run_cli  # noqa: E402
from hexnewton.errors import ConfigError  # noqa: E402

OPTIONS = [
    Option("force", bool, False, "pack everything again, even the parts that are current"),
    Option(
        "resume",
        str,
        None,
        "a folder of an earlier wait's files (hx_small.txz, hx_ckpt.tgz, or their parts) to carry "
        "too, spread over the calls' free room, for `phases.sh restore /tmp/wh` in the last call",
    ),
    Option(
        "leave_out",
        str,
        None,
        "committed folders the GPU phases do not read (comma-separated, e.g. results/ablation), taken out of git's "
        "index and ignored so that every call carries less (the files stay; restore_index=true puts them back)",
    ),
    Option(
        "phases",
        str,
        None,
        "the phases the calls will run, comma-separated (each as `phases.sh start` takes it, e.g. "
        "paper_fragment,a+b): leave out every committed results folder they do not read (instead of leave_out=) and "
        "print the commands with them",
    ),
    Option("restore_index", bool, False, "only put back into git's index what an earlier leave_out= took out"),
]
# what the site parts hold: pack-wheels.sh's packages (x1, x2) and build_site.sh's pure-Python ones (x3: these,
# with what omegaconf requires at run time as its installed metadata says, pure_python_distributions())
WHEEL_DISTRIBUTIONS = ("newton", "warp-lang", "mujoco", "mujoco-warp", "rsl-rl-lib", "tensordict")
PURE_PYTHON_ROOTS = ("omegaconf", "PyYAML", "imageio")
SITE_PARTS = ("x1", "x2", "x3")


def requirement_names(distribution: str) -> list[str]:
    """The distributions ``distribution`` requires at run time (no extras), from its installed metadata."""
    names = []
    for requirement in importlib.metadata.requires(distribution) or []:
        name, _, marker = requirement.partition(";")
        if "extra" not in marker:
            names.append(re.split(r"[\s\[(<>=!~]", name.strip(), maxsplit=1)[0])
    return names


def pure_python_distributions() -> list[str]:
    """What ``.gpu/x3`` carries: PURE_PYTHON_ROOTS and the distributions omegaconf requires (omegaconf 2.3 needs
    antlr4-python3-runtime, 2.4 does not); a distribution that is not installed is listed, so that the check before
    packing names it."""
    names = list(PURE_PYTHON_ROOTS)
    try:
        names += requirement_names("omegaconf")
    except importlib.metadata.PackageNotFoundError:
        pass
    canonical = {}
    for name in names:
        canonical.setdefault(re.sub(r"[-_.]+", "-", name).lower(), name)
    return list(canonical.values())


def packed_distributions() -> list[str]:
    return [*WHEEL_DISTRIBUTIONS, *pure_python_distributions()]


def pack_pure_python(out: str | Path, names: list[str] | None = None) -> None:
    """A gzipped tar of the installed files of ``names`` (default pure_python_distributions(); their modules and
    dist-info), laid out as in site-packages: what install.sh unpacks into the GPU machine's site."""
    import tarfile

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tarfile.open(out, "w:gz") as tar:
        for name in names or pure_python_distributions():
            dist = importlib.metadata.distribution(name)
            for file in dist.files or []:
                if "__pycache__" in file.parts or file.parts[0] == ".." or file.suffix == ".pyc":
                    continue  # compiled files, and scripts installed outside site-packages
                path = Path(dist.locate_file(file))
                if path.is_file():
                    tar.add(path, arcname=str(file))


POLICY_KIT = ("rsl-rl-lib", "tensordict", "pyvers", "cloudpickle", "GitPython", "gitdb", "smmap")
"""The pure-Python distributions that, with x3's, let a GPU machine run hexnewton's policies and PPO update without
the simulator (no Warp, Newton or MuJoCo): tools/offline_gpu/compiled_update_check.py and the update's tests in
tests/test_gpu.py, in one call of about 2 MiB instead of the site's ten."""


def policy_kit_distributions() -> list[str]:
    return [*POLICY_KIT, *pure_python_distributions()]


def pack_policy_kit(gpu_dir: Path) -> Path:
    """``.gpu/policy_kit/policy_site.tgz``: policy_kit_distributions() as site-packages, for the one-call command
    that prepare prints."""
    out = gpu_dir / "policy_kit" / "policy_site.tgz"
    pack_pure_python(out, policy_kit_distributions())
    return out


POLICY_KIT_COMMAND = (
    "mkdir -p /tmp/ps && tar xzf .gpu/policy_kit/policy_site.tgz -C /tmp/ps && export PYTHONPATH=/tmp/ps:$PWD && "
    "python3 tools/offline_gpu/compiled_update_check.py out=$OUT/compiled_update_check.json && "
    'python3 -m pytest -q -rxX tests/test_gpu.py -k "captured_update or concurrent_replays"'
)
"""What one call carrying .gpu/policy_kit runs on a GPU machine (the device tool's $OUT comes back)."""

# what pack_wheels.sh, build_site.sh, precompile.py and pack_policy_kit write into .gpu/ (their parts and work files)
GENERATED = re.compile(r"(p\d+|x\d+|call\d+|warp_cache|wheels|wheels\.tar|part\.\d+|versions\.json|policy_kit)")


def packing_stamp() -> dict[str, str]:
    """What the site parts depend on: the installed version of each packed distribution and the packing recipe."""
    stamp = {}
    for name in packed_distributions():
        try:
            stamp[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            stamp[name] = "not installed"
    recipe = (TOOLS / "build_site.sh").read_bytes()
    stamp["build_site.sh sha256"] = hashlib.sha256(recipe).hexdigest()
    return stamp


def missing_distributions(stamp: dict[str, str]) -> list[str]:
    """Packed distributions not installed here: packing would fail on them, after minutes of work."""
    return [name for name in packed_distributions() if stamp.get(name) == "not installed"]


def why_pack_again(gpu_dir: Path, stamp: dict[str, str]) -> str | None:
    """Why the site parts in ``gpu_dir`` cannot be carried as they are, or None when they can."""
    missing = [part for part in SITE_PARTS if not (gpu_dir / part).is_dir() or not any((gpu_dir / part).iterdir())]
    if missing:
        return f"no site part {', '.join(missing)} in {gpu_dir}"
    stamp_file = gpu_dir / "versions.json"
    if not stamp_file.is_file():
        return f"{stamp_file} is missing (parts of unknown versions)"
    try:
        packed = json.loads(stamp_file.read_text())
    except json.JSONDecodeError as err:
        return f"{stamp_file} is not JSON ({err})"
    changed = [
        f"{key} {packed.get(key, 'absent')} -> {value}" for key, value in stamp.items() if packed.get(key) != value
    ]
    return f"packed from other versions: {'; '.join(changed)}" if changed else None


def kept_entries(gpu_dir: Path) -> list[Path]:
    """The entries of ``gpu_dir`` that no packing step writes, which ``pack-wheels.sh`` would delete."""
    if not gpu_dir.is_dir():
        return []
    return sorted(p for p in gpu_dir.iterdir() if not GENERATED.fullmatch(p.name))


def run_step(command: list[str], what: str) -> None:
    """Run one packing step from the repository root, its output passed through; a failure stops the script."""
    print(f"== {what}: {' '.join(command)}", flush=True)
    t0 = time.monotonic()
    result = subprocess.run(command, cwd=REPO, check=False)
    if result.returncode != 0:
        raise SystemExit(f"error: {what} failed (exit code {result.returncode})")
    print(f"== {what}: {time.monotonic() - t0:.0f} s", flush=True)


def pack_site(gpu_dir: Path, stamp: dict[str, str]) -> None:
    """pack-wheels.sh and build_site.sh, with the entries they would delete moved aside and back."""
    aside = gpu_dir.parent / ".gpu_kept"
    if aside.exists():
        raise ConfigError(
            f"{aside} exists, left by an interrupted run: move what it holds back into {gpu_dir} "
            "(or elsewhere) and delete it, then run this again"
        )
    kept = kept_entries(gpu_dir)
    if kept:
        aside.mkdir()
        for entry in kept:
            shutil.move(str(entry), aside / entry.name)
        print(f"moved aside while packing (pack-wheels.sh empties {gpu_dir.name}/): {', '.join(p.name for p in kept)}")
    try:
        run_step(["bash", str(TOOLS / "pack_wheels.sh")], "wheels")
        run_step(["bash", "tools/offline_gpu/build_site.sh"], "site parts")
        (gpu_dir / "versions.json").write_text(json.dumps(stamp, indent=1) + "\n")
    finally:  # back even when a step failed (a killed run leaves them in .gpu_kept/, refused above next time)
        gpu_dir.mkdir(exist_ok=True)
        for entry in kept:
            shutil.move(str(aside / entry.name), gpu_dir / entry.name)
        if kept:
            aside.rmdir()


CALL_LIMIT = 64 * 2**20
"""[bytes] What one device call carries: the working tree's tracked and untracked-not-ignored files with the named
paths."""
CALL_MARGIN = 2 * 2**20
"""[bytes] Kept free in every call (files added to the tree after this script ran, and the device tool's own
accounting: it refused 62.7 MiB of file contents in 1,989 files, the tree with a call's site part and the extras, and
took 59.9 MiB)."""
TAR_BLOCK = 512
"""[bytes] The working tree is counted as tar members: a 512-byte header per file, its contents padded to 512."""
LAST_CALL_EXTRAS = ("x3", "warp_cache")
"""What the last call carries beside its share of the site: the pure-Python dependencies and the kernel cache."""


def tree_bytes(repo: Path = REPO) -> int:
    """The size of what every device call carries anyway: the files git tracks or would track (not ignored)."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=repo,
        check=True,
        capture_output=True,
    ).stdout.split(b"\0")
    sizes = [(repo / name.decode()).stat().st_size for name in listed if name and (repo / name.decode()).is_file()]
    return sum(TAR_BLOCK + -(-size // TAR_BLOCK) * TAR_BLOCK for size in sizes)


LEFT_OUT_RECORD = ".gpu/left_out.json"
"""What ``leave_out=`` took out of git's index, for ``restore_index=true``."""
EXCLUDE_MARK = "# left out of the GPU calls by tools/offline_gpu/prepare.py leave_out= (restore_index=true removes)"


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=repo, check=True, capture_output=True, text=True).stdout


def _exclude_file(repo: Path) -> Path:
    return repo / _git(repo, "rev-parse", "--git-path", "info/exclude").strip()


def leave_out_of_tree(paths: list[str], repo: Path = REPO) -> None:
    """Take ``paths`` (committed folders no GPU phase reads) out of git's index and ignore them in
    ``.git/info/exclude``, so that the working tree every device call carries (the files git tracks or would track)
    leaves them out; their files stay on disk and in the commits. ``restore_index`` puts them back. Refused while
    anything else is staged (the restore resets these paths' index entries to the last commit) or for a path git
    does not track."""
    if (repo / LEFT_OUT_RECORD).exists():
        raise ConfigError(f"{LEFT_OUT_RECORD} says folders are left out already: restore_index=true first")
    if _git(repo, "diff", "--cached", "--name-only").strip():
        raise ConfigError("leave_out: git's index holds staged changes; commit or unstage them first")
    for path in paths:
        if not _git(repo, "ls-files", "--", path).strip():
            raise ConfigError(
                f"leave_out: {path} holds no file git tracks (give committed folders, e.g. results/ablation)"
            )
    _git(repo, "rm", "-r", "-q", "--cached", "--", *paths)
    exclude = _exclude_file(repo)
    exclude.parent.mkdir(parents=True, exist_ok=True)
    lines = exclude.read_text().splitlines() if exclude.exists() else []
    lines += [EXCLUDE_MARK, *(f"/{path.strip('/')}/" for path in paths)]
    exclude.write_text("\n".join(lines) + "\n")
    record = repo / LEFT_OUT_RECORD
    record.parent.mkdir(parents=True, exist_ok=True)
    record.write_text(json.dumps(paths))
    print(
        f"left out of the calls' working tree (still on disk; put back with restore_index=true before committing: "
        f"git status shows them deleted): {', '.join(paths)}"
    )


def leave_out_anew(paths: list[str], repo: Path = REPO) -> None:
    """Put back what an earlier preparation left out, then leave out ``paths`` (none: the whole tree is carried), so
    that the phases prepared now find every folder they read."""
    restore_index(repo)  # says what it put back
    if paths:
        leave_out_of_tree(paths, repo)


def restore_index(repo: Path = REPO) -> list[str]:
    """Undo ``leave_out_of_tree``: the left-out folders back into git's index as committed, their lines out of
    ``.git/info/exclude``. Returns the folders put back (none if nothing was left out)."""
    record = repo / LEFT_OUT_RECORD
    if not record.exists():
        return []
    paths = json.loads(record.read_text())
    _git(repo, "reset", "-q", "--", *paths)
    exclude = _exclude_file(repo)
    if exclude.exists():
        lines = exclude.read_text().splitlines()
        if EXCLUDE_MARK in lines:
            start = lines.index(EXCLUDE_MARK)
            lines = lines[:start] + lines[start + 1 + len(paths) :]
        exclude.write_text("".join(f"{line}\n" for line in lines))
    record.unlink()
    print(f"put back into git's index: {', '.join(paths)}")
    return paths


RESULT_FOLDERS = ("results/*", "benchmarks/results")
"""The committed folders ``phases=`` may leave out: those of results/, and the benchmarks' records."""
_FUNCTION = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\(\) \{(.*?)^\}", re.S | re.M)
_COMMENT = re.compile(r"(^|\s)#.*$", re.M)
_RESULTS_PATH = re.compile(r"(?:benchmarks/)?results/[A-Za-z0-9_]*(\$)?")


def folders_read_by(phases: list[str], script: str, tests_text: str = "") -> tuple[set[str], set[str]]:
    """What the named phases of ``script`` (phases.sh's text) read of the committed results: the folders they name
    (``results/study``, ``benchmarks/results``) and the prefixes of those they name through a variable
    (``results/robustness_$profile``: ``results/robustness_``), in their own code (comments left out) and in every
    function of the script they call, and in ``tests_text`` (the tests' sources) for a phase that runs pytest.
    Refuses an unknown phase, naming the phases there are."""
    functions = {name: _COMMENT.sub(r"\1", body) for name, body in _FUNCTION.findall(script)}
    known = sorted(name.removeprefix("phase_") for name in functions if name.startswith("phase_"))
    for phase in phases:
        if f"phase_{phase}" not in functions:
            raise ConfigError(f"phases: unknown phase '{phase}'; phases: {' '.join(known)}")
    todo, seen, text = [f"phase_{phase}" for phase in phases], set(), []
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        body = functions[name]
        text.append(body + (tests_text if "pytest" in body else ""))
        todo += [word for word in re.findall(r"[A-Za-z_][A-Za-z0-9_]*", body) if word in functions]
    exact, prefixes = set(), set()
    for match in _RESULTS_PATH.finditer("\n".join(text)):
        path = match.group(0).rstrip("$")
        if path.startswith("benchmarks/"):
            exact.add("benchmarks/results")
        elif match.group(1):
            prefixes.add(path)
        else:
            exact.add(path)
    return exact, prefixes


def folders_to_leave_out(phases: list[str], repo: Path = REPO) -> list[str]:
    """The committed result folders (RESULT_FOLDERS) that the phases do not read (:func:`folders_read_by`), for
    ``leave_out_of_tree``."""
    tests_text = "\n".join(f.read_text() for f in sorted((repo / "tests").glob("*.py")))
    exact, prefixes = folders_read_by(phases, (repo / "tools/offline_gpu/phases.sh").read_text(), tests_text)
    tracked = _git(repo, "ls-files", "--", *RESULT_FOLDERS).splitlines()
    folders = sorted({"/".join(f.split("/")[:2]) for f in tracked})  # results/<name>, benchmarks/results
    return [f for f in folders if f not in exact and not any(f.startswith(p) for p in prefixes)]


def folder_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.is_dir() else 0


def split_for_calls(gpu_dir: Path, tree: int) -> list[list[str]]:
    """Cut the site tarball (the parts in .gpu/x1, .gpu/x2) into ``.gpu/call1 .. callN``, each small enough to travel
    beside the working tree (``tree`` bytes) in one call, the last one also with LAST_CALL_EXTRAS. Returns what each
    call carries (paths relative to the repository). The tree grows with committed results: cut anew every time."""
    parts = sorted(f for name in ("x1", "x2") for f in (gpu_dir / name).glob("site.tar.xz.part-*"))
    total = sum(f.stat().st_size for f in parts)
    extras = sum(folder_bytes(gpu_dir / name) for name in LAST_CALL_EXTRAS)
    room = CALL_LIMIT - CALL_MARGIN - tree
    if room - extras <= 0:
        raise ConfigError(
            f"the working tree ({tree / 2**20:.1f} MiB) leaves no room in a {CALL_LIMIT / 2**20:.0f} MiB "
            f"device call for the site and the kernel cache ({extras / 2**20:.1f} MiB)"
        )
    calls = 1
    while math.ceil(total / calls) > room or math.ceil(total / calls) + extras > room:
        calls += 1
    chunk = math.ceil(total / calls)
    for old in gpu_dir.glob("call*"):
        shutil.rmtree(old)
    with contextlib.ExitStack() as stack:
        sources = [stack.enter_context(open(f, "rb")) for f in parts]
        reader = iter(sources)
        current = next(reader)
        for n in range(calls):
            folder = gpu_dir / f"call{n + 1}"
            folder.mkdir()
            with open(folder / f"site.tar.xz.part-{chr(97 + n // 26)}{chr(97 + n % 26)}", "wb") as out:
                left = chunk
                while left > 0 and current is not None:
                    data = current.read(min(left, 2**24))
                    if not data:
                        current = next(reader, None)
                        continue
                    out.write(data)
                    left -= len(data)
    plan = [[f".gpu/call{n + 1}"] for n in range(calls)]
    plan[-1] += [f".gpu/{name}" for name in LAST_CALL_EXTRAS]
    return plan


RESUME_FILES = ("hx_small.t?z", "hx_small.t?z.part-*", "hx_ckpt.tgz", "hx_ckpt.tgz.part-*")
"""What `phases.sh wait` brings back for `restore` on a fresh machine."""
PART_BYTES = 15 * 2**20
"""The size of an archive's parts, as `phases.sh wait` cuts them (the device tool brings back 16 MiB a file)."""


def merge_new_into_small(resume: Path) -> bool:
    """Fold ``hx_new.txz`` (what a restored machine's `wait` packs: the files changed since `restore`) into the
    folder's ``hx_small`` archive, so that the folder again holds one whole state for the next `restore`; both may
    be in parts. Returns whether there was anything to fold."""
    new = sorted(resume.glob("hx_new.txz*"))
    if not new:
        return False
    small = sorted(resume.glob("hx_small.t?z*"))
    if not small:
        raise ConfigError(f"resume={resume}: hx_new.txz is there without the hx_small archive it updates")
    staging = resume / ".merge"
    shutil.rmtree(staging, ignore_errors=True)
    (staging / "hx").mkdir(parents=True)
    for archive in (small, new):  # the older state first, then what changed on top of it
        data = b"".join(f.read_bytes() for f in archive)
        how = "xzf" if ".tgz" in archive[0].name else "xJf"
        subprocess.run(["tar", how, "-", "-C", str(staging / "hx")], input=data, check=True)
    merged = staging / "hx_small.txz"
    subprocess.run(
        ["tar", "cJf", str(merged), "-C", str(staging / "hx"), "."],
        check=True,
        env=dict(os.environ, XZ_OPT="-T0 -6"),
    )
    for f in small + new:
        f.unlink()
    data = merged.read_bytes()
    if len(data) <= PART_BYTES:
        (resume / "hx_small.txz").write_bytes(data)
    else:
        for n, start in enumerate(range(0, len(data), PART_BYTES)):
            suffix = chr(ord("a") + n // 26) + chr(ord("a") + n % 26)
            (resume / f"hx_small.txz.part-{suffix}").write_bytes(data[start : start + PART_BYTES])
    shutil.rmtree(staging)
    print(f"merged hx_new.txz into {resume}/hx_small.txz ({len(data) / 2**20:.1f} MiB)")
    return True


def add_resume_files(gpu_dir: Path, plan: list[list[str]], tree: int, resume: Path) -> list[list[str]]:
    """Copy an earlier wait's files (RESUME_FILES in ``resume``) into the calls of ``plan`` where they fit beside the
    working tree (largest first, into the first call with room), and into calls of their own after them where they
    do not. Every call copies its folder into /tmp/wh, where `phases.sh restore /tmp/wh` finds them. Returns the
    plan with those calls added."""
    files = sorted((f for pattern in RESUME_FILES for f in resume.glob(pattern)), key=lambda f: -f.stat().st_size)
    if not any(f.name.startswith("hx_small.") for f in files):
        raise ConfigError(f"resume={resume}: no hx_small.txz or .tgz there (a `phases.sh wait`'s files)")
    room = CALL_LIMIT - CALL_MARGIN - tree
    carried = [sum(folder_bytes(gpu_dir.parent / path) for path in carry) for carry in plan]
    plan = [list(carry) for carry in plan]
    for f in files:
        size = f.stat().st_size
        fits = [n for n, used in enumerate(carried) if used + size <= room]
        if not fits:
            if size > room:
                raise ConfigError(f"{f} ({size / 2**20:.1f} MiB) does not fit a device call beside the working tree")
            folder = gpu_dir / f"call{len(plan) + 1}"
            folder.mkdir()
            plan.append([f".gpu/{folder.name}"])
            carried.append(0)
            fits = [len(plan) - 1]
        n = fits[0]
        shutil.copy2(f, gpu_dir / f"call{n + 1}" / f.name)
        carried[n] += size
    return plan


def call_commands(plan: list[list[str]], installs: int, resumed: bool, phases: list[str] | None = None) -> list[str]:
    """The command of each call of ``plan``: every call copies its folder into /tmp/wh; call ``installs`` (the last of
    the site's) installs; the last call restores an earlier wait's files, if any, and starts ``phases`` (a
    placeholder where none are given)."""
    commands = []
    for n in range(1, len(plan) + 1):
        parts = [f"{'mkdir -p /tmp/wh && ' if n == 1 else ''}cp .gpu/call{n}/* /tmp/wh/"]
        if n == installs:
            parts.append("source tools/offline_gpu/install.sh")
        if n == len(plan) and resumed:
            if n != installs:
                parts.append("source tools/offline_gpu/install.sh")
            parts.append("bash tools/offline_gpu/phases.sh restore /tmp/wh")
        if n == len(plan):
            started = " ".join(phases) if phases else "<phases>"
            parts.append(
                f"bash tools/offline_gpu/phases.sh start {started} && bash tools/offline_gpu/phases.sh wait 520"
            )
        commands.append(" && ".join(parts))
    return commands


def main(argv: list[str]) -> int:
    own, _ = parse_options(argv, OPTIONS)
    if own["restore_index"]:
        if not restore_index():
            print("nothing was left out: git's index is as it was")
        return 0
    if own["leave_out"] and own["phases"]:
        raise ConfigError("give phases= (which leaves out what those phases do not read) or leave_out=, not both")
    force = own["force"]
    gpu_dir = REPO / ".gpu"
    stamp = packing_stamp()
    missing = missing_distributions(stamp)
    if missing:  # a fresh checkout lacking omegaconf once failed after 9.6 min of packing
        raise ConfigError(
            f"{', '.join(missing)} not installed here, and the site parts carry them; "
            f'install the project first: pip install -e ".[dev]"'
        )
    phases = [spec for spec in (own["phases"] or "").split(",") if spec]
    leave_out = [path.strip("/") for path in (own["leave_out"] or "").split(",") if path.strip("/")]
    if phases:
        leave_out = folders_to_leave_out([name for spec in phases for name in spec.split("+")])
    leave_out_anew(leave_out)  # before the packing's minutes: a refusal here costs nothing
    reason = "force=true" if force else why_pack_again(gpu_dir, stamp)
    if reason is None:
        print(
            f"site parts {', '.join(SITE_PARTS)} are current (newton {stamp['newton']}, warp-lang "
            f"{stamp['warp-lang']}, {gpu_dir / 'versions.json'}): not packed again"
        )
    else:
        print(f"packing the site parts ({reason})")
        pack_site(gpu_dir, stamp)
    run_step([sys.executable, "tools/offline_gpu/precompile.py"], "kernel cache")
    kit = pack_policy_kit(gpu_dir)
    tree = tree_bytes()
    plan = split_for_calls(gpu_dir, tree)
    installs = len(plan)
    if own["resume"]:
        merge_new_into_small(Path(own["resume"]))
        plan = add_resume_files(gpu_dir, plan, tree, Path(own["resume"]))
    print(f"ready to carry beside the working tree ({tree / 2**20:.1f} MiB), one call after another (within 30 s):")
    for n, (carry, command) in enumerate(zip(plan, call_commands(plan, installs, bool(own["resume"]), phases)), 1):
        mib = sum(folder_bytes(REPO / path) for path in carry) / 2**20
        print(f"  call {n}: carry {json.dumps(carry)} ({mib:.1f} MiB): {command}")
    print("  then: bash tools/offline_gpu/phases.sh wait 560, call after call")
    print(
        f"or, without the simulator (the PPO update's checks), one call: carry "
        f'[".gpu/policy_kit"] ({kit.stat().st_size / 2**20:.1f} MiB): {POLICY_KIT_COMMAND}'
    )
    return 0


if __name__ == "__main__":
    run_cli(main, OPTIONS)
