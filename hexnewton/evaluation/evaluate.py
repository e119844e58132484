"""Evaluating a checkpoint as the paper did: N episodes in parallel, per-episode returns and end reasons to CSV
(``scripts/evaluate.py`` is its command line)."""

from __future__ import annotations

from pathlib import Path

from hexnewton.cli import parse_options
from hexnewton.config import CONFIG_KEYS
from hexnewton.errors import ConfigError
from hexnewton.evaluation.options import EVALUATE_OPTIONS
from hexnewton.run_dirs import outputs_beside


def count_rows(path: Path) -> int | str:
    """Data rows of an episode CSV, or "?" if it cannot be read."""
    try:
        with open(path) as f:
            return max(sum(1 for _ in f) - 1, 0)
    except (OSError, UnicodeDecodeError):
        return "?"


def main(argv: list[str]) -> int:
    args, overrides = parse_options(argv, EVALUATE_OPTIONS, CONFIG_KEYS)
    checkpoint = Path(args["checkpoint"])
    out = (
        Path(args["out"])
        if args["out"]
        else outputs_beside(checkpoint.parent) / "eval" / f"{checkpoint.stem}_{args['terrain']}.csv"
    )
    if out.suffix != ".csv" or out.is_dir():  # checked before the work: its summary goes beside it as .json
        raise ConfigError(f"out={out} must name a .csv file (the summary is written beside it as .json)")
    if out.exists() and not args["replace"]:
        raise ConfigError(
            f"{out} already holds an evaluation of {count_rows(out)} episodes; give another out= or replace=true"
        )
    import json

    from hexnewton.config import dotted_overrides, resolve_device
    from hexnewton.evaluation.episodes import evaluation_config, load_policy, run_episodes, summarize, write_episode_csv
    from hexnewton.rl import training
    from hexnewton.run_dirs import atomic_write_text

    training.PRINT_MODELS = args["verbose"]
    episodes = args["episodes"]
    cfg = evaluation_config(
        checkpoint,
        args["terrain"],
        episodes,
        resolve_device(args["device"]),
        args["joint_noise"],
        {"seed": args["seed"], **dotted_overrides(overrides)},
    )
    env, _, policy = load_policy(checkpoint, cfg)
    results, _ = run_episodes(env, policy, stochastic=args["stochastic"])
    summary = {
        "checkpoint": str(checkpoint),
        "terrain": args["terrain"],
        "device": str(env.device),
        **summarize(results),
    }
    # replace=true: say so when an earlier evaluation's files are replaced (once the new ones are complete)
    replaced = f" (replaced an earlier evaluation there, of {count_rows(out)} episodes)" if out.is_file() else ""
    write_episode_csv(out, results)
    atomic_write_text(out.with_suffix(".json"), json.dumps(summary, indent=1))
    print(
        f"{args['terrain']}: return {summary['mean_return']:.2f} ± {summary['std_return']:.2f} over {episodes} "
        "episodes | "
        f"v {summary['mean_forward_velocity']:+.3f} m/s | distance {summary['mean_distance']:.2f} m | falls "
        f"{summary['falls']} | "
        f"self-collisions {summary['self_collisions']} | off the terrain {summary['off_terrain']} -> {out}{replaced}"
    )
    return 0
