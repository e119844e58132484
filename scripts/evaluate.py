"""Evaluate a checkpoint as the paper did: N episodes (run in parallel), per-episode returns to CSV.

    python scripts/evaluate.py checkpoint=logs/hexapod_flat/<run>/model_208.pt terrain=rough_010 episodes=100
    python scripts/evaluate.py checkpoint=... terrain=flat episodes=100 device=cuda out=results/eval.csv

terrain= takes a named evaluation terrain (flat, rough_005, rough_010, rough_015, bumpy_2cm, bumpy_4cm:
tasks/eval_terrains.yaml) or any registered terrain, one of your own with env.terrain.module=<module or .py file that
registers it>; env.terrain.params.<name>=<value> sets its parameters. Prints mean, std, mean forward velocity [m/s],
distance [m] and falls; writes <run>/eval/<checkpoint>_<terrain>.csv and .json (or out=<file>.csv and the .json beside
it; for a run among the repository's committed results, logs/from_results/<its path>/eval/..., so that nothing git
tracks changes). An existing evaluation there is kept and the call refused before any work, unless replace=true; files
are replaced only once the new ones are complete. Episodes start from the default pose with every joint moved by up to
joint_noise [rad] (default 0.05), from seed=12345: the same starts for every controller.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import Option, parse_options, run_cli  # noqa: E402
from hexnewton.config import CONFIG_KEYS, EVAL_INIT_JOINT_NOISE, EVAL_SEED  # noqa: E402
from hexnewton.errors import ConfigError  # noqa: E402
from hexnewton.run_dirs import outputs_beside  # noqa: E402

OPTIONS = [
    Option("checkpoint", str, None, "a model_<N>.pt of a training run", required=True),
    Option("terrain", str, "flat", "a named evaluation terrain or a registered terrain (see above)"),
    Option("episodes", int, 100, "episodes, all run at once", minimum=1),
    Option("device", str, "auto", "auto (cuda where available, else cpu), cpu, cuda or cuda:N"),
    Option("out", str, None, "the .csv to write (unset: <run>/eval/<checkpoint>_<terrain>.csv); its .json beside it"),
    Option(
        "stochastic",
        bool,
        False,
        "actions drawn from the policy's Gaussian (the original's evaluation) instead of its mean",
    ),
    Option("seed", int, EVAL_SEED, "seed of the starts: the same starts for every controller", minimum=0),
    Option(
        "joint_noise", float, EVAL_INIT_JOINT_NOISE, "[rad] every joint of a start moved by up to this much", minimum=0
    ),
    Option("replace", bool, False, "replace an earlier evaluation at out (once the new one is complete)"),
    Option("verbose", bool, False, "print rsl-rl's model summary while loading"),
]


def count_rows(path: Path) -> int | str:
    """Data rows of an episode CSV, or "?" if it cannot be read."""
    try:
        with open(path) as f:
            return max(sum(1 for _ in f) - 1, 0)
    except (OSError, UnicodeDecodeError):
        return "?"


def main(argv: list[str]) -> int:
    args, overrides = parse_options(argv, OPTIONS, CONFIG_KEYS)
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


if __name__ == "__main__":
    run_cli(main, OPTIONS)
