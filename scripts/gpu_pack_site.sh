#!/usr/bin/env bash
# Here, once per version change: turn the wheels of ../shared/gpu/pack-wheels.sh (.gpu/p1 .. .gpu/pN) into a site
# directory installed for the GPU machine's Python 3.12 and xz-compressed, split into parts of 48 MiB:
# .gpu/x1 .. .gpu/xM (three today, against the wheels' five, because xz packs warp.so a third smaller than the
# wheel's zip). scripts/gpu_install.sh on the GPU machine unpacks them. Takes ~3 min on 2 cores.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
mkdir -p "$work/wheels"
cat .gpu/p*/part.* | tar x -C "$work/wheels"
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target "$work/site312" \
  --platform manylinux_2_28_x86_64 --python-version 3.12 --implementation cp --only-binary=:all: "$work"/wheels/*.whl
tar cf - -C "$work" site312 | xz -T0 -6 >"$work/site.tar.xz"
rm -rf .gpu/x[0-9]*
split -b 48M "$work/site.tar.xz" "$work/site.tar.xz.part-"
n=0
for f in "$work"/site.tar.xz.part-*; do
  n=$((n + 1)); mkdir -p ".gpu/x$n"; mv "$f" ".gpu/x$n/"
done
ls -la .gpu/x*/
