#!/usr/bin/env bash
# Download the wheels a GPU host without a package index lacks, for its Python 3.12, at the versions of the
# project's dependency lock (requirements.lock), and split them into parts of at most 48 MiB (.gpu/p1 .. .gpu/pN,
# ignored by git through .git/info/exclude). build_site.sh turns them into an installed site.
#
#   bash tools/offline_gpu/pack_wheels.sh [NAME==VERSION ...]      # from the repository root; extra wheels may be named
set -euo pipefail
root=$(git rev-parse --show-toplevel)
cd "$root"
grep -qx '/.gpu/' .git/info/exclude 2>/dev/null || echo '/.gpu/' >> .git/info/exclude
grep -qx '/.gpu_kept/' .git/info/exclude 2>/dev/null || echo '/.gpu_kept/' >> .git/info/exclude  # prepare.py's folder aside

# what the host lacks: the physics, kernels and PPO packages and their small dependencies, pinned as locked
wanted="newton warp-lang mujoco mujoco-warp rsl-rl-lib tensordict glfw pyopengl websockets gitpython gitdb smmap pyvers"
pins=()
for name in $wanted; do
  pin=$(grep -iE "^${name}==" requirements.lock || true)
  [ -n "$pin" ] || { echo "pack_wheels: $name is not in requirements.lock" >&2; exit 2; }
  pins+=("$pin")
done
pins+=("$@")

rm -rf .gpu/wheels .gpu/p[0-9]* && mkdir -p .gpu/wheels
for pin in "${pins[@]}"; do
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux2014_x86_64 --platform manylinux1_x86_64 -d .gpu/wheels "$pin"
done
tar cf - -C .gpu/wheels . | split -b 48M -d -a 1 - .gpu/part.
n=0
for part in .gpu/part.*; do
  n=$((n + 1)); mkdir -p ".gpu/p$n"; mv "$part" ".gpu/p$n/"
done
rm -rf .gpu/wheels
echo "packed ${#pins[@]} wheels into $n parts: $(du -sh .gpu/p[0-9]* | tr '\n' ' ')"
