#!/usr/bin/env bash
# On the GPU machine: assemble the wheel parts sent by ../shared/gpu/README.md's calls and install them
# into /tmp/site. Source it: `source scripts/gpu_install.sh` (sets PYTHONPATH).
set -e
if [ ! -d /tmp/site ]; then
  cat /tmp/wh/part.* | tar x -C /tmp/wh
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site /tmp/wh/*.whl
fi
# a kernel cache brought back by scripts/gpu_session.sh from an earlier machine (carried as .gpu/warp_cache)
if ls .gpu/warp_cache/warp_cache.tgz.part-* >/dev/null 2>&1 && [ ! -d "$HOME/.cache/warp" ]; then
  mkdir -p "$HOME/.cache" && cat .gpu/warp_cache/warp_cache.tgz.part-* | tar xz -C "$HOME/.cache"
fi
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
set +e
