#!/usr/bin/env bash
# On the GPU machine: assemble the wheel parts sent by ../shared/gpu/README.md's calls and install them
# into /tmp/site. Source it: `source scripts/gpu_install.sh` (sets PYTHONPATH).
set -e
if [ ! -d /tmp/site ]; then
  cat /tmp/wh/part.* | tar x -C /tmp/wh
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site /tmp/wh/*.whl
fi
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
set +e
