#!/usr/bin/env bash
# 2026-12-21, this project's CPU machine: bash benchmarks/results/cpu/triangle_pairs/run.sh (from the repo root)
set -eu
here=benchmarks/results/cpu/triangle_pairs
# the tibia capsule ending 7.9 mm above the foot centre instead of at it: the part left out lies inside the foot sphere
# (sqrt(0.012^2 - 0.009^2) = 7.94 mm), so the robot's collision volume is the same
sed -e 's|<origin xyz="0 0 -0.059" rpy="0 0 0"/>|<origin xyz="0 0 -0.05505" rpy="0 0 0"/>|' \
    -e 's|<capsule radius="0.009" height="0.118"/>|<capsule radius="0.009" height="0.1101"/>|' \
    robots/phantomx/phantomx.urdf > /tmp/phantomx_short_tibia.urdf
for arch in decentralized centralized; do
  python $here/pairs.py results/study/train/flat/${arch}_s0/model_157.pt rough_010 2>/dev/null | tail -6
  python $here/pairs.py results/study/train/flat/${arch}_s0/model_157.pt rough_010 env.urdf=/tmp/phantomx_short_tibia.urdf 2>/dev/null | tail -6
done
