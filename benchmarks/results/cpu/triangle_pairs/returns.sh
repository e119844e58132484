#!/usr/bin/env bash
# 2026-12-21, this project's CPU machine: do the tibia capsule's last 7.9 mm (inside the foot sphere) change how two
# flat-trained controllers walk on rough_010? 32 episodes from the evaluation's starts each, both tibia capsules.
# Run after run.sh (which writes /tmp/phantomx_short_tibia.urdf).
set -eu
D=benchmarks/results/cpu/triangle_pairs
for c in decentralized_s0 centralized_s0; do
  python scripts/evaluate.py checkpoint=results/study/train/flat/$c/model_157.pt terrain=rough_010 episodes=32 \
    out=$D/${c}_rough_010_urdf_tibia.csv > $D/${c}_rough_010_urdf_tibia.log 2>&1 &
  python scripts/evaluate.py checkpoint=results/study/train/flat/$c/model_157.pt terrain=rough_010 episodes=32 \
    env.urdf=/tmp/phantomx_short_tibia.urdf out=$D/${c}_rough_010_short_tibia.csv > $D/${c}_rough_010_short_tibia.log 2>&1 &
  wait
done
