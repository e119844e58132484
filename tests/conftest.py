"""Shared fixtures. Environments are expensive to build (Newton model + MuJoCo Warp), so tests share them
per module and restore them with ``env.reset()``."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parent.parent

USER_SCRIPTS = [
    "train.py",
    "play.py",
    "evaluate.py",
    "study.py",
    "report.py",
    "plot_run.py",
    "export_study.py",
    "terrain_stats.py",
    "crash_test.py",
    "benchmark.py",
    "lock_dependencies.py",
    "robustness.py",
]
"""The scripts a user runs, each with --help and typed options."""


LIBRARY_MAINS = {
    "study": "hexnewton.study.protocol",
    "report": "hexnewton.study.report",
    "export_study": "hexnewton.study.export",
    "train": "hexnewton.rl.train",
    "play": "hexnewton.evaluation.play",
    "evaluate": "hexnewton.evaluation.evaluate",
    "benchmark": "hexnewton.study.benchmark",
    "crash_test": "hexnewton.rl.crash_test",
    "lock_dependencies": "hexnewton.lock",
    "robustness": "hexnewton.study.robustness",
}
"""Scripts whose work is a library module's ``main(argv)``: the script only answers --help and calls it."""


def script_main(name: str):
    """The library ``main(argv)`` that ``scripts/<name>.py`` runs."""
    import importlib

    return importlib.import_module(LIBRARY_MAINS[name]).main


def has_cuda() -> bool:
    return torch.cuda.is_available()


def pytest_collection_modifyitems(config, items):
    if has_cuda():
        return
    skip = pytest.mark.skip(reason="needs a CUDA GPU")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


def make_env(
    num_envs: int = 4,
    seed: int | list[int] = 0,
    terrain: str | None = None,
    terrain_override: dict | None = None,
    group_size: int | None = None,
    **env_overrides,
):
    """A CPU env; ``terrain`` names an evaluation terrain, ``terrain_override`` gives name/params directly; ``seed``
    and ``group_size`` as for :class:`HexapodEnv`."""
    from omegaconf import OmegaConf

    from hexnewton.config import EnvCfg, TerrainCfg, eval_terrain
    from hexnewton.sim.env import HexapodEnv

    cfg = EnvCfg()
    for key, value in env_overrides.items():
        setattr(cfg, key, value)
    if terrain is not None:
        cfg.terrain = OmegaConf.to_object(eval_terrain(terrain))
    if terrain_override is not None:
        cfg.terrain = TerrainCfg(**terrain_override)
    return HexapodEnv(cfg, num_envs, device="cpu", seed=seed, group_size=group_size)


def step_with_random_actions(env, steps: int, generator: torch.Generator) -> None:
    """Step ``env`` ``steps`` times with actions drawn uniformly from [-1, 1] by ``generator``."""
    for _ in range(steps):
        env.step(torch.rand(env.num_envs, env.num_actions, generator=generator) * 2 - 1)


@pytest.fixture(scope="module")
def position_env():
    return make_env(4, action_mode="position")


@pytest.fixture(scope="module")
def torque_env():
    return make_env(4, action_mode="torque")


def run_script(script: str, *args: str, cwd: Path, timeout: int = 300) -> subprocess.CompletedProcess:
    """Run ``scripts/<script>`` with key=value args; returns the finished process (never raises on exit code)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(
        [sys.executable, str(REPO / "scripts" / script), *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def script_options(script: str) -> list:
    """A script's OPTIONS list, read without running the script (each script defines it before its heavy imports;
    the study's commands take theirs from hexnewton.study.options)."""
    from hexnewton.cli import Option

    name = script.removesuffix(".py")
    if name in LIBRARY_MAINS:
        from hexnewton import lock
        from hexnewton.evaluation import options as evaluation_options
        from hexnewton.rl import options as rl_options
        from hexnewton.study import options as study_options

        return {
            "study": study_options.STUDY_OPTIONS,
            "report": study_options.REPORT_OPTIONS,
            "export_study": study_options.EXPORT_OPTIONS,
            "train": rl_options.TRAIN_OPTIONS,
            "play": evaluation_options.PLAY_OPTIONS,
            "evaluate": evaluation_options.EVALUATE_OPTIONS,
            "benchmark": study_options.BENCHMARK_OPTIONS,
            "crash_test": rl_options.CRASH_TEST_OPTIONS,
            "lock_dependencies": lock.LOCK_OPTIONS,
            "robustness": study_options.ROBUSTNESS_OPTIONS,
        }[name]

    source = (REPO / "scripts" / script).read_text()
    start = source.index("OPTIONS = [")
    depth, end = 0, start
    for end in range(start + len("OPTIONS = "), len(source)):
        depth += {"[": 1, "]": -1}.get(source[end], 0)
        if depth == 0:
            break
    names = {"Option": Option, "EVAL_SEED": 12345, "EVAL_INIT_JOINT_NOISE": 0.05}
    for node in ast.parse(source).body:  # the script's literal constants (MODES = (...)) the list may name
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            try:
                names[node.targets[0].id] = ast.literal_eval(node.value)
            except ValueError:
                pass
    exec(source[start : end + 1], names)  # noqa: S102 - the list literal alone, of this repository's own script
    return names["OPTIONS"]
