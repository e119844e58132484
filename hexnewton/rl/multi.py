"""Many learners on one simulator: K independent controllers trained side by side on K x N worlds.

Each learner owns a group of N envs with its own seed (``HexapodEnv(seed=[...], group_size=N)``), its own
rsl-rl algorithm and its own torch random stream, so a learner trained beside others sees exactly what it
would see alone; the GPU is full even when each learner uses a small batch.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch
from omegaconf import DictConfig

from hexnewton.errors import ConfigError
from hexnewton.rl.training import EnvSlice, HexRunner, Simulator, seed_everything, train_simulators
from hexnewton.sim.env import HexapodEnv

SHARED_KEYS = (
    "env",
    "num_envs",
    "device",
    "ppo.num_steps_per_env",
    "policy.matmul_precision",
)  # the last is process-wide


def check_shareable(cfgs: list[DictConfig]) -> None:
    """Learners can share a simulator if their env, env count, device and rollout length agree."""
    from omegaconf import OmegaConf

    first = cfgs[0]
    for cfg in cfgs[1:]:
        for key in SHARED_KEYS:
            if OmegaConf.select(cfg, key) != OmegaConf.select(first, key):
                raise ConfigError(f"learners sharing a simulator must agree on '{key}'")


def build_learners(cfgs: list[DictConfig], log_dirs: list[Path | None]) -> tuple[HexapodEnv, list[HexRunner]]:
    """One simulator with ``len(cfgs)`` groups of ``num_envs`` envs, and one runner per config."""
    check_shareable(cfgs)
    first = cfgs[0]
    env = HexapodEnv(
        first.env,
        first.num_envs * len(cfgs),
        device=str(first.device),
        seed=[int(c.seed) for c in cfgs],
        group_size=first.num_envs,
    )
    runners = []
    for group, (cfg, log_dir) in enumerate(zip(cfgs, log_dirs)):
        seed_everything(cfg.seed)  # the same initial weights as the learner alone
        runner = HexRunner(EnvSlice(env, group), cfg, log_dir)
        cuda = runner.device.startswith("cuda")
        runner.rng_state = (torch.get_rng_state(), torch.cuda.get_rng_state(runner.device) if cuda else None)
        runners.append(runner)
    return env, runners


def train_together(
    env: HexapodEnv,
    runners: list[HexRunner],
    total_iterations: int,
    batched_updates: bool = False,
    on_iteration: Callable[[int], None] | None = None,
) -> None:
    """Train every learner up to ``total_iterations`` (each from where its checkpoint left it); with
    ``batched_updates`` the PPO updates of learners of one architecture run as one vmapped computation;
    ``on_iteration(n)`` after each iteration (n: iterations done in this call)."""
    train_simulators([simulator_to(env, runners, total_iterations)], batched_updates, on_iteration)


def simulator_to(
    env: HexapodEnv, runners: list[HexRunner], total_iterations: int, rng_seed: int | None = None
) -> Simulator:
    """The simulator and its learners, each to be trained up to ``total_iterations`` from where its checkpoint left
    it (:func:`hexnewton.rl.training.train_simulators`)."""
    return Simulator(env, runners, [max(0, total_iterations - r.current_learning_iteration) for r in runners], rng_seed)
