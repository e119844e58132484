"""Training one controller from the command line: the config from a task (or a task file, or a resumed run's
checkpoint), torchrun's ranks, the run folder and its lock, and the training loop (``scripts/train.py`` is its
command line; its ``--help`` lists every option and config key)."""

from __future__ import annotations

import math
import os
import shutil
import sys
import time
from pathlib import Path

from omegaconf import OmegaConf

from hexnewton.cli import parse_options
from hexnewton.config import (
    CONFIG_KEYS,
    changed_keys,
    config_from_dict,
    from_yaml_text,
    iterations_for,
    load_config,
    steps_per_iteration,
    to_yaml,
)
from hexnewton.errors import ConfigError
from hexnewton.rl.checkpoints import newest_valid_checkpoint, read_checkpoint
from hexnewton.rl.options import TRAIN_OPTIONS
from hexnewton.run_dirs import (
    LOCK_NAME,
    RunLock,
    atomic_write_text,
    remove_stale_temporaries,
    truncate_progress,
)


def distributed_overrides(argv: list[str], task_file: str | None = None) -> tuple[list[str], int, int]:
    """Under torchrun: each rank gets its own GPU (cuda:LOCAL_RANK) and seed (seed + RANK); returns
    (argv with those overrides, rank, world size)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return argv, 0, 1
    rank, local = int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))
    # NVLink multicast stays off on shared machines (it can take the host's GPUs out of service)
    for key, value in (
        ("NCCL_NVLS_ENABLE", "0"),
        ("TORCH_SYMM_MEM_DISABLE_MULTICAST", "1"),
        ("NVSHMEM_DISABLE_NVLS", "1"),
    ):
        os.environ.setdefault(key, value)
    base = load_config(argv, task_file=task_file)
    if not str(base.device).startswith("cuda"):
        raise ConfigError("torchrun training needs device=cuda (one GPU per rank)")
    if base.algorithm == "shac":
        raise ConfigError("algorithm=shac trains on one device: run scripts/train.py without torchrun")
    extra = [f"device=cuda:{local}", f"seed={base.seed + rank}"]
    if base.run_name is None and not base.resume:
        extra.append(
            f"run_name={base.arch}_{base.mode}_s{base.seed}_{os.environ.get('TORCHELASTIC_RUN_ID', 'torchrun')}"
        )
    return [*argv, *extra], rank, world


def resumed_config(checkpoint: Path, overrides: list[str]):
    """The run config a resume continues with: the one stored in the checkpoint (``config.yaml`` beside it is a
    readable copy; where it is missing, unreadable or different, that is said, and it is written anew), with the
    command line's overrides on top."""
    stored = read_checkpoint(checkpoint)["infos"].get("config_yaml")
    saved = checkpoint.parent / "config.yaml"
    if stored is None:  # a checkpoint older than the stored config: config.yaml is all there is
        if not saved.is_file():
            raise ConfigError(f"{checkpoint} stores no config and '{saved}' does not exist: nothing to resume with")
        return load_config(overrides, base=saved)
    cfg = from_yaml_text(stored, f"the config stored in {checkpoint}")
    try:
        on_disk = from_yaml_text(saved.read_text(), str(saved)) if saved.is_file() else None
        differ = None if on_disk is None else changed_keys(OmegaConf.to_container(on_disk), OmegaConf.to_container(cfg))
        problem = (
            f"'{saved}' is missing"
            if on_disk is None
            else (f"'{saved}' differs from the checkpoint's config in {', '.join(differ[:5])}" if differ else None)
        )
    except (ConfigError, OSError, UnicodeDecodeError, ValueError) as err:
        problem = f"'{saved}' cannot be read ({str(err).splitlines()[0][:120]})"
    if problem:
        print(
            f"note: {problem}; resuming with the config stored in {checkpoint.name} (config.yaml is written anew)",
            file=sys.stderr,
        )
    return config_from_dict(OmegaConf.to_container(cfg), overrides, f"the config stored in {checkpoint}")


def iterations_left(cfg, done_iterations: int, done_env_steps: int, world: int = 1) -> int:
    """Iterations still to train: up to ``max_iterations``, else until ``total_env_steps`` counts the steps already
    taken (a resume with another num_envs trains what is left of the budget, not its iterations)."""
    if cfg.max_iterations is not None:
        return iterations_for(cfg, world) - done_iterations
    per_iteration = steps_per_iteration(cfg, world)
    return max(0, math.ceil((cfg.total_env_steps - done_env_steps) / per_iteration))


CPU_ENVS_NOTE = 64
"""A training on the CPU of more envs than this, with device left to auto, prints a note (the task files size runs
for a GPU)."""


def main(argv: list[str]) -> int:
    own, argv = parse_options(argv, TRAIN_OPTIONS, CONFIG_KEYS)
    argv, rank, world = distributed_overrides(argv, own["task_file"])
    cfg = load_config(argv, task_file=own["task_file"])
    # imported once the config has been read, so a bad override is refused in 2-3 s (importing torch) and not after
    # the ~13 s that importing Newton, Warp and rsl-rl takes (both measured on the CPU)
    from hexnewton.rl import training
    from hexnewton.rl.shac import SHACTrainer
    from hexnewton.rl.training import build_training, seed_everything

    training.PRINT_MODELS = own["verbose"]
    if cfg.device == "cpu" and cfg.num_envs > CPU_ENVS_NOTE and not any(a.startswith("device=") for a in argv):
        print(
            f"note: no CUDA device here, so this trains on the CPU with the task's {cfg.num_envs} envs, sized for a "
            f"GPU: hours; for a short run give num_envs=16 max_iterations=8 (the ETA follows the first iteration)",
            file=sys.stderr,
            flush=True,
        )

    checkpoint, created = None, None
    if cfg.resume:
        checkpoint = newest_valid_checkpoint(cfg.resume)
        run_dir = checkpoint.parent
        lock = RunLock(run_dir)
        cfg = resumed_config(checkpoint, [a for a in argv if not a.startswith("resume=")])
    else:
        trainer = "shac" if cfg.algorithm == "shac" else cfg.mode
        run_name = cfg.run_name or f"{cfg.arch}_{trainer}_s{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}"
        run_dir = Path(cfg.log_root) / cfg.task / run_name
        if run_dir.exists() and any(p.name != LOCK_NAME for p in run_dir.iterdir()):
            raise ConfigError(
                f"run directory '{run_dir}' already exists; pick another run_name or continue it with resume={run_dir}"
            )
        missing = [p for p in [run_dir, *run_dir.parents] if not p.exists()]
        created = missing[-1] if missing else None  # the topmost folder this run makes
        lock = RunLock(run_dir)
    for stale in remove_stale_temporaries(run_dir):
        print(f"note: removed {stale}, left by a write that was killed", file=sys.stderr)
    try:
        if cfg.algorithm == "shac":  # its own (differentiable) robots: the runner and the env in one
            seed_everything(cfg.seed)
            runner = env = SHACTrainer(cfg, run_dir)
        else:
            runner, env = build_training(cfg, run_dir)
    except BaseException:  # a refused config leaves no directory behind
        lock.unlock()
        if created is not None and all(p.name == LOCK_NAME for p in created.rglob("*") if p.is_file()):
            shutil.rmtree(created)
        raise
    if checkpoint is not None:
        runner.load(checkpoint)
        truncate_progress(run_dir, runner.current_learning_iteration)
        print(f"resuming {checkpoint} at iteration {runner.current_learning_iteration + 1}", flush=True)
    remaining = iterations_left(cfg, runner.current_learning_iteration, runner.total_env_steps, world)
    total = runner.current_learning_iteration + max(remaining, 0)
    if rank != 0:
        runner.learn(max(remaining, 0))
        return 0
    atomic_write_text(run_dir / "config.yaml", to_yaml(cfg))
    print(
        f"task {cfg.task} | arch {cfg.arch} | graph {cfg.graph} | "
        + ("algorithm shac" if cfg.algorithm == "shac" else f"mode {cfg.mode}")
        + f" | {cfg.num_envs} envs on "
        f"{env.device} "
        f"| {total} iterations x {steps_per_iteration(cfg, world):,} steps | logs {run_dir}"
        + (f" | {world} GPUs" if world > 1 else ""),
        flush=True,
    )
    if remaining <= 0:
        print(f"nothing to do: {runner.current_learning_iteration} of {total} iterations are done")
        return 0
    try:
        runner.learn(remaining)
    except KeyboardInterrupt:
        runner.save(run_dir / f"model_{runner.current_learning_iteration}.pt")
        print(f"interrupted; saved {run_dir / f'model_{runner.current_learning_iteration}.pt'}", file=sys.stderr)
        return 130
    print(f"done: {run_dir / f'model_{runner.current_learning_iteration}.pt'}")
    lock.unlock()
    return 0
