r"""The paper-profile study's seed-0 and seed-1 controllers trained on the 0.10 m map, evaluated on it with the body
box's contacts by Newton's pipeline and in closed form: 32 sampled episodes each from the same starts.

    python benchmarks/results/cpu/box_contacts/evaluate_both.py \
        benchmarks/results/cpu/box_contacts/paper_rough_controllers.json
"""

import json
import sys
import time

import numpy as np

from hexnewton.evaluation.episodes import evaluation_config, load_policy, run_episodes

rows = []
for seed in (0, 1):
    for arch in ("centralized", "decentralized"):
        checkpoint = f"results/study_paper/train/rough_010/{arch}_s{seed}/model_5000.pt"
        for which in ("newton", "closed_form"):
            cfg = evaluation_config(checkpoint, None, 32, "cpu", overrides={"env.solver.box_contacts": which})
            env, _, policy = load_policy(checkpoint, cfg)
            start = time.perf_counter()
            result, _ = run_episodes(env, policy, stochastic=True, progress_every=10**9)
            returns = np.asarray(result["return"], float)
            rows.append(
                {
                    "controller": checkpoint,
                    "box_contacts": which,
                    "episodes": 32,
                    "mean_return": round(float(returns.mean()), 2),
                    "sem_return": round(float(returns.std(ddof=1) / np.sqrt(len(returns))), 2),
                    "mean_distance_m": round(float(np.mean(result["distance"])), 2),
                    "falls": int(np.sum(result["fell"])),
                    "wall_s": round(time.perf_counter() - start, 1),
                }
            )
            print(rows[-1], flush=True)
            with open(sys.argv[1], "w") as f:
                json.dump(rows, f, indent=1)
