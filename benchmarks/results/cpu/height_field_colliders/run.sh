#!/usr/bin/env bash
# 2026-12-21, this machine's CPU (2 cores): two flat-trained controllers of results/study on rough_015 (the roughest
# evaluation map, where a leg's shank meets the bumps most), 32 episodes from the evaluation's starts, with every
# collision shape touching the height field (the default) and with the feet and body alone.
set -eu
D=benchmarks/results/cpu/height_field_colliders
for c in centralized_s0 decentralized_s0; do
  for colliders in all feet_and_body; do
    python scripts/evaluate.py checkpoint=results/study/train/flat/$c/model_157.pt terrain=rough_015 episodes=32 \
      env.solver.height_field_colliders=$colliders out=$D/${c}_rough_015_$colliders.csv > $D/${c}_rough_015_$colliders.log 2>&1 &
  done
  wait
done
