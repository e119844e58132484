# 2026-12-20 (CPU, 2 threads): two flat-trained controllers of results/study on the rough_010 evaluation map with
# the diamond-square roughness varied (max height 0.10 m, seed 1001, 3 x 3 tiles). Run from the repository root:
#   DIR=/tmp/rgh bash benchmarks/results/cpu/map_roughness/run.sh > evaluate.log
set -eu
mkdir -p "$DIR"
for r in 0.5 0.6 0.7 0.8; do for c in decentralized_s0 centralized_s0; do
  cp -r results/study/train/flat/$c "$DIR/${c}_$r"
  echo "== roughness $r $c"
  python scripts/evaluate.py checkpoint="$DIR/${c}_$r/model_157.pt" terrain=rough_010 episodes=10 env.terrain.params.roughness=$r 2>&1 | tail -1
done; done
