#!/usr/bin/env bash
# 2026-12-22, this project's CPU machine (2 cores): Newton's height-field contacts against the closed-form leg contacts
# (env.solver.leg_contacts=closed_form), 32 episodes from the evaluation's starts on rough_010, two at a time.
set -eu
D=benchmarks/results/cpu/leg_contacts
for c in decentralized_s0 centralized_s0; do   # trained on rough_010 (with Newton's contacts)
  for lc in newton closed_form; do
    ( time python scripts/evaluate.py checkpoint=results/study/train/rough_010/$c/model_157.pt terrain=rough_010 \
      episodes=32 env.solver.leg_contacts=$lc out=$D/${c}_$lc.csv ) > $D/${c}_$lc.log 2>&1 &
  done
  wait
done
for c in decentralized_s0 centralized_s0; do   # trained on the plane; Newton's contacts: cpu/triangle_pairs
  ( time python scripts/evaluate.py checkpoint=results/study/train/flat/$c/model_157.pt terrain=rough_010 \
    episodes=32 env.solver.leg_contacts=closed_form out=$D/flat_${c}_closed_form.csv ) > $D/flat_${c}_closed_form.log 2>&1 &
done
wait
