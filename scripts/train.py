"""Train a hexapod controller with PPO.

    python scripts/train.py task=hexapod_flat                    # GPU defaults from the task file
    python scripts/train.py task=hexapod_flat device=cpu num_envs=16 max_iterations=3
    python scripts/train.py task=hexapod_rough arch=centralized seed=3 ppo.learning_rate=3e-4
    python scripts/train.py resume=logs/hexapod_flat/<run>        # continue the newest valid checkpoint

Writes logs/<task>/<run>/: model_<iterations>.pt checkpoints, TensorBoard events, progress.csv and the
resolved config.yaml.
"""

from __future__ import annotations

import csv
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.checkpoints import checkpoints_in, newest_valid_checkpoint  # noqa: E402
from hexnewton.cli import run_cli  # noqa: E402
from hexnewton.config import iterations_for, load_config, to_yaml  # noqa: E402
from hexnewton.errors import ConfigError  # noqa: E402


def truncate_progress(run_dir: Path, iterations: int) -> None:
    """Drop progress rows written after the checkpoint a resumed run restarts from."""
    path = run_dir / "progress.csv"
    if not path.exists():
        return
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    keep = [row for row in rows if int(row["iteration"]) <= iterations]
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        writer.writeheader()
        writer.writerows(keep)


def distributed_overrides(argv: list[str]) -> tuple[list[str], int, int]:
    """Under torchrun: each rank gets its own GPU (cuda:LOCAL_RANK) and seed (seed + RANK); returns
    (argv with those overrides, rank, world size)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return argv, 0, 1
    rank, local = int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))
    # NVLink multicast stays off on shared machines (it can take the host's GPUs out of service)
    for key, value in (("NCCL_NVLS_ENABLE", "0"), ("TORCH_SYMM_MEM_DISABLE_MULTICAST", "1"), ("NVSHMEM_DISABLE_NVLS", "1")):
        os.environ.setdefault(key, value)
    base = load_config(argv)
    if not str(base.device).startswith("cuda"):
        raise ConfigError("torchrun training needs device=cuda (one GPU per rank)")
    extra = [f"device=cuda:{local}", f"seed={base.seed + rank}"]
    if base.run_name is None and not base.resume:
        extra.append(f"run_name={base.arch}_{base.mode}_s{base.seed}_{os.environ.get('TORCHELASTIC_RUN_ID', 'torchrun')}")
    return [*argv, *extra], rank, world


def main(argv: list[str]) -> int:
    argv, rank, world = distributed_overrides(argv)
    cfg = load_config(argv)
    # imported once the config has been read, so a bad override is refused in 2-3 s (importing torch) and not after
    # the ~13 s that importing Newton, Warp and rsl-rl takes (both measured on the CPU)
    from hexnewton.training import build_training

    checkpoint = None
    if cfg.resume:
        checkpoint = newest_valid_checkpoint(cfg.resume)
        run_dir = checkpoint.parent
        saved = run_dir / "config.yaml"
        if not saved.is_file():
            raise ConfigError(f"run directory '{run_dir}' has no config.yaml to resume from")
        cfg = load_config([a for a in argv if not a.startswith("resume=")], base=saved)
    else:
        run_name = cfg.run_name or f"{cfg.arch}_{cfg.mode}_s{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}"
        run_dir = Path(cfg.log_root) / cfg.task / run_name
        if run_dir.exists() and checkpoints_in(run_dir):
            raise ConfigError(f"run directory '{run_dir}' already holds checkpoints; pick another run_name or resume={run_dir}")
    runner, env = build_training(cfg, run_dir)
    if checkpoint is not None:
        runner.load(checkpoint)
        truncate_progress(run_dir, runner.current_learning_iteration)
        print(f"resuming {checkpoint} at iteration {runner.current_learning_iteration + 1}", flush=True)
    total = iterations_for(cfg, world)
    remaining = total - runner.current_learning_iteration
    if rank != 0:
        runner.learn(max(remaining, 0))
        return 0
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(to_yaml(cfg))
    print(f"task {cfg.task} | arch {cfg.arch} | graph {cfg.graph} | mode {cfg.mode} | {cfg.num_envs} envs on {env.device} "
          f"| {total} iterations x {cfg.ppo.num_steps_per_env * cfg.num_envs * world:,} steps | logs {run_dir}"
          + (f" | {world} GPUs" if world > 1 else ""), flush=True)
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
    return 0


if __name__ == "__main__":
    run_cli(main)
