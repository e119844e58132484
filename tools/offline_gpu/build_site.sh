#!/usr/bin/env bash
# Here, once per version change: turn the wheels of tools/offline_gpu/pack_wheels.sh (.gpu/p1 .. .gpu/pN) into a site
# directory installed for the GPU machine's Python 3.12 and xz-compressed, split into parts of 46 MiB:
# .gpu/x1, .gpu/x2 (two calls, against the wheels' five), and .gpu/x3 (1.4 MiB of pure-Python dependencies, below).
# What the GPU runs never imports is left out (tests, examples, MuJoCo's experimental studio and Filament renderer,
# C headers: 88 MB of 532), and xz's dictionary is larger than its preset's (warp.so alone is 291 MB with long-range
# repeats): 88 MiB instead of 123.
# tools/offline_gpu/install.sh on the GPU machine unpacks them. Takes ~7 min on 2 cores (xz with this dictionary is one
# thread).
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
mkdir -p "$work/wheels"
cat .gpu/p*/part.* | tar x -C "$work/wheels"
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target "$work/site312" \
  --platform manylinux_2_28_x86_64 --python-version 3.12 --implementation cp --only-binary=:all: "$work"/wheels/*.whl
site=$work/site312
rm -rf "$site"/mujoco/experimental "$site"/mujoco/include "$site"/mujoco/_render_filament*.so "$site"/mujoco_warp/test_data \
  "$site"/newton/tests "$site"/warp/tests "$site"/warp/examples
tar cf - -C "$work" site312 | xz -T1 --lzma2=preset=9e,dict=384MiB >"$work/site.tar.xz"
rm -rf .gpu/x[0-9]*
split -b 46M "$work/site.tar.xz" "$work/site.tar.xz.part-"
n=0
for f in "$work"/site.tar.xz.part-*; do
  n=$((n + 1)); mkdir -p ".gpu/x$n"; mv "$f" ".gpu/x$n/"
done
# the pure-Python dependencies the wheels lack and the GPU machine does not have (its Python 3.12 has torch, numpy,
# scipy, matplotlib, tensorboard, onnx): omegaconf and what it requires, PyYAML (its pure-Python fallback there),
# imageio, as installed here (prepare.pure_python_distributions); .gpu/x3, sent with the second call and unpacked
# by tools/offline_gpu/install.sh
python3 -c 'import sys; sys.path.insert(0, "tools/offline_gpu"); from prepare import pack_pure_python; pack_pure_python(sys.argv[1])' \
  .gpu/x3/pydeps.tgz
ls -la .gpu/x*/
