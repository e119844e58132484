r"""The paper-profile study's seed-0 and seed-1 controllers trained on flat, evaluated on the paper profile's flat
ground (a plane of friction 10, MuJoCo Warp's contacts) and on a flat height field of the same friction (a 48 m map,
all heights 0, spawned 1.5 m inside its -x edge: nothing within reach of its far edge; Newton's pipeline with the
legs' and the body's contacts in closed form): 32 sampled episodes each from the same starts. Whether a flat
training terrain could share one simulator with the map (every world on height-field contacts) without moving what
the flat controllers do.

    python benchmarks/results/cpu/flat_as_height_field/evaluate_both.py \
        benchmarks/results/cpu/flat_as_height_field/paper_flat_controllers.json
"""

import json
import sys
import time

import numpy as np

from hexnewton.evaluation.episodes import evaluation_config, load_policy, run_episodes, summarize
from hexnewton.study.profiles import evaluation_terrain

EPISODES = 32
GROUNDS = {
    "plane": evaluation_terrain("paper", "flat", []),
    "flat_height_field": {
        "env.terrain": {
            "name": "slope",
            "params": {"angle": 0.0, "size": 48.0, "resolution": 481},
            "seed": 0,
            "friction": 10.0,
            "module": None,
        },
        "env.off_terrain": "no_progress",
        "env.spawn_point": [-22.5, 0.0],
    },
}

rows = []
for seed in (0, 1):
    for arch in ("centralized", "decentralized"):
        checkpoint = f"results/study_paper/train/flat/{arch}_s{seed}/model_5000.pt"
        for ground, overrides in GROUNDS.items():
            cfg = evaluation_config(checkpoint, "flat", EPISODES, "cpu", overrides=overrides)
            env, _, policy = load_policy(checkpoint, cfg)
            start = time.perf_counter()
            result, _ = run_episodes(env, policy, stochastic=True, progress_every=10**9)
            summary = summarize(result)
            rows.append(
                {
                    "controller": checkpoint,
                    "ground": ground,
                    "contact_pipeline": env.contact_pipeline,
                    **summary,
                    "sem_return": summary["std_return"] / np.sqrt(summary["episodes"]),
                    "wall_s": round(time.perf_counter() - start, 1),
                }
            )
            print(rows[-1], flush=True)
            with open(sys.argv[1], "w") as f:
                json.dump(rows, f, indent=1)
