r"""The paper-profile study's seed-0 controllers trained on flat (physics steps of 5 ms, 8 per 40 ms control step),
evaluated on flat with longer physics steps of the same control step: 5 of 8 ms, 4 of 10 ms. 8 sampled episodes
each from the same starts. Whether fewer, longer physics steps (a simulation 1.6-2x cheaper) leave what the
controllers do where it was.

    python benchmarks/results/cpu/paper_physics_step/evaluate_steps.py \
        benchmarks/results/cpu/paper_physics_step/paper_flat_controllers.json
"""

import json
import sys
import time

import numpy as np

from hexnewton.errors import ConfigError
from hexnewton.evaluation.episodes import evaluation_config, load_policy, run_episodes, summarize
from hexnewton.study.profiles import evaluation_terrain

EPISODES = 8
STEPS = {"5 ms x 8": (0.005, 8), "8 ms x 5": (0.008, 5), "10 ms x 4": (0.01, 4)}

rows = []
for arch in ("centralized", "decentralized"):
    checkpoint = f"results/study_paper/train/flat/{arch}_s0/model_5000.pt"
    for name, (dt, substeps) in STEPS.items():
        overrides = {**evaluation_terrain("paper", "flat", []), "env.physics_dt": dt, "env.decimation": substeps}
        cfg = evaluation_config(checkpoint, "flat", EPISODES, "cpu", overrides=overrides)
        row = {"controller": checkpoint, "physics_step": name}
        try:
            env, _, policy = load_policy(checkpoint, cfg)
        except ConfigError as err:
            row["error"] = str(err)
        else:
            start = time.perf_counter()
            result, _ = run_episodes(env, policy, stochastic=True, progress_every=10**9)
            summary = summarize(result)
            row.update(summary, sem_return=summary["std_return"] / np.sqrt(summary["episodes"]))
            row["wall_s"] = round(time.perf_counter() - start, 1)
        rows.append(row)
        print(row, flush=True)
        with open(sys.argv[1], "w") as f:
            json.dump(rows, f, indent=1)
