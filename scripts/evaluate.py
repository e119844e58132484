"""Evaluate a checkpoint as the paper did: N episodes (run in parallel), per-episode returns to CSV.

    python scripts/evaluate.py checkpoint=logs/hexapod_flat/<run>/model_208.pt terrain=rough_010 episodes=100
    python scripts/evaluate.py checkpoint=... terrain=flat episodes=100 device=cuda out=results/eval.csv

Terrains: flat, rough_005, rough_010, rough_015 (tasks/eval_terrains.yaml). Prints mean, std, mean
forward velocity [m/s], distance [m] and falls; writes <run>/eval/<checkpoint>_<terrain>.csv and .json (or out=<file>.csv
and the .json beside it). An existing evaluation there is kept and the call refused before any work, unless
replace=true; files are replaced only once the new ones are complete.
Episodes start from the default pose with every joint moved by up to joint_noise [rad] (default 0.05), from
seed=12345: the same starts for every controller.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import bool_arg, run_cli, split_script_args  # noqa: E402
from hexnewton.config import dotted_overrides  # noqa: E402
from hexnewton.errors import ConfigError
from hexnewton.run_dirs import atomic_write_text  # noqa: E402
from hexnewton.evaluation import (EVAL_INIT_JOINT_NOISE, EVAL_SEED, evaluation_config, load_policy,  # noqa: E402
                                  run_episodes, summarize, write_episode_csv)

DEFAULTS = {"checkpoint": None, "terrain": "flat", "episodes": 100, "device": "cpu", "out": None, "stochastic": "false", "seed": EVAL_SEED,
            "joint_noise": EVAL_INIT_JOINT_NOISE, "replace": "false"}


def count_rows(path: Path) -> int | str:
    """Data rows of an episode CSV, or "?" if it cannot be read."""
    try:
        with open(path) as f:
            return max(sum(1 for _ in f) - 1, 0)
    except (OSError, UnicodeDecodeError):
        return "?"


def main(argv: list[str]) -> int:
    args, overrides = split_script_args(argv, DEFAULTS)
    if "checkpoint" not in args:
        raise ConfigError("checkpoint=<path to model_N.pt> is required")
    episodes = int(args["episodes"])
    if episodes <= 0:
        raise ConfigError(f"episodes must be positive, got {episodes}")
    stochastic = bool_arg(args, "stochastic")
    checkpoint = Path(args["checkpoint"])
    out = Path(args["out"]) if args.get("out") else checkpoint.parent / "eval" / f"{checkpoint.stem}_{args['terrain']}.csv"
    if out.suffix != ".csv" or out.is_dir():  # checked before the work: its summary goes beside it as .json
        raise ConfigError(f"out={out} must name a .csv file (the summary is written beside it as .json)")
    if out.exists() and not bool_arg(args, "replace"):
        raise ConfigError(f"{out} already holds an evaluation of {count_rows(out)} episodes; give another out= or "
                          "replace=true")
    extra = dotted_overrides(overrides)
    cfg = evaluation_config(checkpoint, args["terrain"], episodes, args["device"], args["joint_noise"],
                            {"seed": int(args["seed"]), **extra})
    env, _, policy = load_policy(checkpoint, cfg)
    results, _ = run_episodes(env, policy, stochastic=stochastic)
    summary = {"checkpoint": str(checkpoint), "terrain": args["terrain"], "device": str(env.device), **summarize(results)}
    # replace=true: say so when an earlier evaluation's files are replaced (once the new ones are complete)
    replaced = f" (replaced an earlier evaluation there, of {count_rows(out)} episodes)" if out.is_file() else ""
    write_episode_csv(out, results)
    atomic_write_text(out.with_suffix(".json"), json.dumps(summary, indent=1))
    print(f"{args['terrain']}: return {summary['mean_return']:.2f} ± {summary['std_return']:.2f} over {episodes} episodes | "
          f"v {summary['mean_forward_velocity']:+.3f} m/s | distance {summary['mean_distance']:.2f} m | falls {summary['falls']} | "
          f"self-collisions {summary['self_collisions']} | off the terrain {summary['off_terrain']} -> {out}{replaced}")
    return 0


if __name__ == "__main__":
    run_cli(main)
