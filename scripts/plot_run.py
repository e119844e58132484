r"""Plot columns of runs' progress.csv against env steps or training time, one panel each, one line per run.

python scripts/plot_run.py run=logs/hexapod_rough/<run> columns=gpu_memory_mb,guarded_resets,mean_return out=soak.png
python scripts/plot_run.py run=logs/hexapod_flat/<ppo run>,logs/hexapod_flat/<shac run> \
    columns=mean_forward_velocity x=wall_clock out=ppo_vs_shac.png

Training time is the sum of each iteration's collect_s and update_s (both trainers record them).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import Option, parse_options, run_cli  # noqa: E402
from hexnewton.errors import ConfigError  # noqa: E402

OPTIONS = [
    Option("run", str, None, "run directories or their progress.csv, comma-separated", required=True, listed=True),
    Option(
        "columns",
        str,
        "mean_return,steps_per_s,gpu_memory_mb,guarded_resets",
        "progress.csv columns, one panel each, comma-separated",
    ),
    Option("x", str, "env_steps", "the horizontal axis", choices=("env_steps", "wall_clock")),
    Option("out", str, None, "the PNG to write (unset: progress.png beside the first run's progress.csv)"),
    Option("title", str, "", "the figure's title"),
]


def main(argv: list[str]) -> int:
    own, _ = parse_options(argv, OPTIONS)
    paths = []
    for run in own["run"].split(","):
        progress = Path(run) / "progress.csv" if Path(run).is_dir() else Path(run)
        if not progress.is_file():
            raise ConfigError(f"no progress.csv at {progress}")
        paths.append(progress)
    from hexnewton.study.plots import plot_progress_columns

    out = Path(own["out"] or paths[0].with_name("progress.png"))
    labels = [p.parent.name for p in paths]
    try:
        plot_progress_columns(paths, own["columns"].split(","), out, title=own["title"], x=own["x"], labels=labels)
    except KeyError as err:
        raise ConfigError(str(err.args[0])) from None
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    run_cli(main, OPTIONS)
