"""Plot columns of a run's progress.csv against env steps, one panel each.

python scripts/plot_run.py run=logs/hexapod_rough/<run> columns=gpu_memory_mb,guarded_resets,mean_return out=soak.png
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import Option, parse_options, run_cli  # noqa: E402
from hexnewton.errors import ConfigError  # noqa: E402

OPTIONS = [
    Option("run", str, None, "a run directory or its progress.csv", required=True),
    Option(
        "columns",
        str,
        "mean_return,steps_per_s,gpu_memory_mb,guarded_resets",
        "progress.csv columns, one panel each, comma-separated",
    ),
    Option("out", str, None, "the PNG to write (unset: progress.png beside progress.csv)"),
    Option("title", str, "", "the figure's title"),
]


def main(argv: list[str]) -> int:
    own, _ = parse_options(argv, OPTIONS)
    progress = Path(own["run"])
    progress = progress / "progress.csv" if progress.is_dir() else progress
    if not progress.is_file():
        raise ConfigError(f"no progress.csv at {progress}")
    from hexnewton.study.plots import plot_progress_columns

    out = Path(own["out"] or progress.with_name("progress.png"))
    try:
        plot_progress_columns(progress, own["columns"].split(","), out, title=own["title"])
    except KeyError as err:
        raise ConfigError(str(err.args[0])) from None
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    run_cli(main, OPTIONS)
