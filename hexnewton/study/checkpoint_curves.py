"""Every checkpoint of some training runs evaluated the same way (``scripts/evaluate.py``'s episodes, the same starts),
against the env steps and the training time each had when saved: learning curves of what a controller does in the
MuJoCo Warp environment, whatever trained it (``scripts/checkpoint_curves.py`` is its command line)."""

from __future__ import annotations

import json
from pathlib import Path

from hexnewton.cli import parse_options
from hexnewton.config import CONFIG_KEYS
from hexnewton.errors import ConfigError
from hexnewton.study.options import CHECKPOINT_CURVE_OPTIONS

SUMMARY_KEYS = ("episodes", "mean_return", "std_return", "mean_forward_velocity", "mean_distance", "falls")
"""What a curve's row takes of each checkpoint's evaluation summary."""


def curve(run: Path, evaluated: dict[int, dict]) -> list[dict]:
    """One row per evaluated checkpoint: its iteration, env steps and training time [s] (``progress.csv``'s
    collection and update times summed to that iteration) beside the evaluation's summary."""
    import numpy as np

    from hexnewton.study.plots import read_progress, wall_clock

    progress = read_progress(run / "progress.csv") if (run / "progress.csv").is_file() else {}
    training_s = wall_clock(progress) if progress else None
    rows = []
    for iteration, summary in sorted(evaluated.items()):
        at = np.flatnonzero(progress["iteration"] <= iteration)[-1] if progress else None
        rows.append(
            {
                "iteration": iteration,
                "env_steps": int(progress["env_steps"][at]) if at is not None else None,
                "training_s": float(training_s[at]) if at is not None else None,
                **{k: summary[k] for k in SUMMARY_KEYS},
            }
        )
    return rows


def main(argv: list[str]) -> int:
    args, overrides = parse_options(argv, CHECKPOINT_CURVE_OPTIONS, CONFIG_KEYS)
    from hexnewton.rl.checkpoints import checkpoints_in

    runs = [Path(r) for r in args["runs"].split(",")]
    saved = {run: checkpoints_in(run)[::-1] for run in runs}  # oldest first
    for run, found in saved.items():
        if not found:
            raise ConfigError(f"no model_<N>.pt in {run}: runs= takes training run directories")
    names = [run.name for run in runs]
    if len(set(names)) < len(names):
        raise ConfigError(f"runs= holds runs of the same name {names}: their evaluations would share a folder")
    from hexnewton.evaluation import evaluate
    from hexnewton.run_dirs import atomic_write_text
    from hexnewton.study.plots import plot_checkpoint_curves

    out = Path(args["out"])
    evaluations = {}
    for run in runs:
        evaluated = {}
        for checkpoint in saved[run]:
            iteration = int(checkpoint.stem.split("_")[-1])
            csv = out / run.name / f"{checkpoint.stem}_{args['terrain']}.csv"
            if not csv.with_suffix(".json").is_file():  # evaluated before: kept (delete it to evaluate again)
                print(f"{run.name}: {checkpoint.name}", flush=True)
                argv_eval = [f"checkpoint={checkpoint}", f"terrain={args['terrain']}", f"out={csv}"]
                argv_eval += [f"episodes={args['episodes']}", f"device={args['device']}"]
                stochastic = f"stochastic={str(args['stochastic']).lower()}"
                evaluate.main([*argv_eval, stochastic, "replace=true", *overrides])  # replace: a CSV without summary
            evaluated[iteration] = json.loads(csv.with_suffix(".json").read_text())
        evaluations[run.name] = curve(run, evaluated)
    atomic_write_text(out / "evaluations.json", json.dumps(evaluations, indent=1))
    plot_checkpoint_curves(evaluations, out / "curves.png", title=args["title"], terrain=args["terrain"])
    print(
        f"{sum(len(v) for v in evaluations.values())} checkpoints -> {out / 'evaluations.json'}, {out / 'curves.png'}"
    )
    return 0
