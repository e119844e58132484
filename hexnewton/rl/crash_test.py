"""SIGKILLs at random moments of training and evaluation, then every checkpoint, resume and evaluation file checked
(``scripts/crash_test.py`` is its command line)."""

from __future__ import annotations

import json
import os
import platform
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hexnewton.cli import package_versions, parse_options
from hexnewton.errors import ConfigError
from hexnewton.rl.checkpoints import checkpoints_in, read_checkpoint
from hexnewton.rl.options import CRASH_TEST_OPTIONS
from hexnewton.robot import REPO_ROOT

TRAIN_SCRIPT, EVALUATE_SCRIPT = REPO_ROOT / "scripts" / "train.py", REPO_ROOT / "scripts" / "evaluate.py"
"""The command lines killed: training and evaluation as a user runs them."""

TRAIN = [
    "task=hexapod_flat",
    "device=cpu",
    "num_envs=4",
    "ppo.num_steps_per_env=4",
    "save_interval=1",
    "max_iterations=100000",
    "run_name=crash",
]


def wait_for(predicate, timeout: float) -> bool:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def check_run(run_dir: Path, verified: set[str]) -> dict:
    """What a kill may not break: every checkpoint loads (those not in ``verified`` are read, then added to it);
    returns the newest's iteration and env steps."""
    bad = []
    for path in checkpoints_in(run_dir):
        if path.name in verified:
            continue
        try:
            read_checkpoint(path)
            verified.add(path.name)
        except ConfigError as err:
            bad.append(f"{path.name}: {err}")
    newest = checkpoints_in(run_dir)[0] if checkpoints_in(run_dir) else None
    data = read_checkpoint(newest) if newest is not None else None
    return {
        "checkpoints": len(checkpoints_in(run_dir)),
        "unreadable": bad,
        "newest_iteration": data["iter"] if data else 0,
        "newest_env_steps": data["infos"]["env_steps"] if data else 0,
    }


def final_resume(run_dir: Path, root: Path, expected: tuple[int, int]) -> dict:
    """After the last kill: resume once more, for one iteration, and check that it continued after the newest
    checkpoint (so that the last kill's recovery is checked too, not only those a later trial resumed)."""
    iteration = expected[0]
    result = subprocess.run(
        [
            sys.executable,
            str(TRAIN_SCRIPT),
            f"resume={run_dir}",
            f"max_iterations={iteration + 1}",
        ],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=600,
    )
    data = (
        read_checkpoint(run_dir / f"model_{iteration + 1}.pt")
        if (run_dir / f"model_{iteration + 1}.pt").is_file()
        else None
    )
    return {
        "trial": "final resume",
        "exit_code": result.returncode,
        "resumed_correctly": result.returncode == 0
        and data is not None
        and f"resuming {run_dir / f'model_{iteration}.pt'} at iteration {iteration + 1}" in result.stdout
        and data["infos"]["env_steps"] == 16 * (iteration + 1),
    }


def main(argv: list[str]) -> int:
    args, _ = parse_options(argv, CRASH_TEST_OPTIONS)
    kills, eval_every, max_wait = args["kills"], args["eval_every"], args["max_wait"]
    rng = random.Random(args["seed"])
    root = Path(tempfile.mkdtemp(prefix="hexnewton_crash_"))
    run_dir = root / "hexapod_flat" / "crash"
    trials, expected, verified = [], None, set()  # expected: (iteration, env steps) the next resume must start from
    for trial in range(kills):
        has_checkpoints = run_dir.exists() and bool(checkpoints_in(run_dir))
        evaluating = trial % eval_every == eval_every - 1 and has_checkpoints
        if evaluating:
            newest = checkpoints_in(run_dir)[0]
            command = [
                sys.executable,
                str(EVALUATE_SCRIPT),
                f"checkpoint={newest}",
                "episodes=4",
                "env.episode_length=400",
                f"out={root / 'eval' / f'trial{trial}.csv'}",
            ]
            started = lambda: True  # noqa: E731
            wait = rng.uniform(0.0, 4 * max_wait)  # from the start: its imports and build take ~10-15 s
        else:
            command = [
                sys.executable,
                str(TRAIN_SCRIPT),
                *([f"resume={run_dir}"] if has_checkpoints else [*TRAIN, f"log_root={root}"]),
            ]
            wait = rng.uniform(0.0, max_wait)  # from its first new checkpoint
            before = len(checkpoints_in(run_dir)) if run_dir.exists() else 0
            started = lambda before=before: run_dir.exists() and len(checkpoints_in(run_dir)) > before  # noqa: E731
        log = open(root / f"trial{trial}.log", "w")
        proc = subprocess.Popen(command, cwd=root, stdout=log, stderr=subprocess.STDOUT)
        if not wait_for(lambda: started() or proc.poll() is not None, 300):
            raise SystemExit(f"trial {trial}: {command[1]} did not start working within 300 s")
        time.sleep(wait)
        exited_before = proc.poll()
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        log.close()
        text = (root / f"trial{trial}.log").read_text()
        state = check_run(run_dir, verified)
        record = {
            "trial": trial,
            "killed": "evaluate" if evaluating else "train",
            "after_s": round(wait, 2),
            "exited_before_the_kill": exited_before,
            **state,
            "env_steps_consistent": state["newest_env_steps"] == 16 * state["newest_iteration"],
        }
        if not evaluating and expected is not None:
            record["resumed_correctly"] = (
                f"resuming {run_dir / f'model_{expected[0]}.pt'} at iteration {expected[0] + 1}" in text
            )
        if evaluating:
            csvs = list((root / "eval").glob("*.csv")) if (root / "eval").exists() else []
            record["partial_evaluations"] = [p.name for p in csvs if p.read_text().count("\n") != 5]
        trials.append(record)
        expected = (state["newest_iteration"], state["newest_env_steps"])
        print(json.dumps(record), flush=True)
    final = final_resume(run_dir, root, expected)
    print(json.dumps(final), flush=True)
    train_trials = [t for t in trials if t["killed"] == "train"]
    resumes = [t for t in train_trials if "resumed_correctly" in t] + [final]
    summary = {
        "what": "SIGKILL at random moments of training (a checkpoint every iteration) and evaluation, CPU "
        f"({os.cpu_count()}-core {platform.machine()} machine; `python scripts/crash_test.py "
        f"{' '.join(argv)}`)",
        "date": time.strftime("%Y-%m-%d"),
        "versions": package_versions(),
        "kills": kills,
        "kills_in_training": len(train_trials),
        "kills_in_evaluation": kills - len(train_trials),
        "processes_finished_before_their_kill": sum(t["exited_before_the_kill"] is not None for t in trials),
        "unreadable_checkpoints": sum(len(t["unreadable"]) for t in trials),
        "resumes": len(resumes),
        "resumes_continuing_correctly": sum(t["resumed_correctly"] for t in resumes),
        "partial_evaluation_files": sum(len(t.get("partial_evaluations", [])) for t in trials),
        "inconsistent_env_steps": sum(not t["env_steps_consistent"] for t in trials),
        "trials": [*trials, final],
    }
    out = Path(args["out"])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(summary, indent=1))
    print(
        f"{kills} kills ({summary['kills_in_evaluation']} in evaluation): {summary['unreadable_checkpoints']} "
        f"unreadable checkpoints, {summary['resumes_continuing_correctly']}/{summary['resumes']} resumes continued "
        f"correctly, {summary['partial_evaluation_files']} partial evaluation files -> {out}"
    )
    return 0
