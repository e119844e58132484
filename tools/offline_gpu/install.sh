#!/usr/bin/env bash
# On the GPU machine: install the packages sent by ../shared/gpu/README.md's calls into $HX_SITE (default /tmp/site).
# Source it: `source tools/offline_gpu/install.sh` (sets PYTHONPATH). Two forms of what was sent are accepted:
#   /tmp/wh/site.tar.xz.part-*  a site directory installed here for Python 3.12 (pip --target --platform) and
#                               xz-compressed: 88 MiB, two calls instead of the wheels' five
#   /tmp/wh/part.*              tools/offline_gpu/pack_wheels.sh's wheel tarball parts, installed with pip
set -e
HX_SITE=${HX_SITE:-/tmp/site}
if [ ! -d "$HX_SITE" ]; then
  if ls /tmp/wh/site.tar.xz.part-* >/dev/null 2>&1; then
    cat /tmp/wh/site.tar.xz.part-* | python3 -c '
import sys, tarfile
tarfile.open(fileobj=sys.stdin.buffer, mode="r|xz").extractall("/tmp/site_unpack", filter="tar")'
    mv /tmp/site_unpack/site312 "$HX_SITE"  # the directory name tools/offline_gpu/build_site.sh packs
  else
    cat /tmp/wh/part.* | tar x -C /tmp/wh
    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$HX_SITE" /tmp/wh/*.whl
  fi
fi
# pure-Python dependencies the GPU machine lacks (omegaconf and what it requires, PyYAML, imageio), packed by
# tools/offline_gpu/build_site.sh as .gpu/x3/pydeps.tgz and sent with the second call
if [ -f .gpu/x3/pydeps.tgz ] && [ ! -d "$HX_SITE/omegaconf" ]; then
  tar xzf .gpu/x3/pydeps.tgz -C "$HX_SITE"
fi
# the kernel cache (carried as .gpu/warp_cache, xz-compressed): what tools/offline_gpu/precompile.py compiled on the CPU
# machine, with what an earlier GPU machine compiled and tools/offline_gpu/phases.sh brought back. Unpacked once per
# machine, by whichever call carries it (a marker, not warp's folder, says so: an earlier call's `import warp` may
# have made that folder already)
if ls .gpu/warp_cache/warp_cache.txz.part-* >/dev/null 2>&1 && [ ! -f "$HOME/.cache/hx_warp_cache_unpacked" ]; then
  mkdir -p "$HOME/.cache" && cat .gpu/warp_cache/warp_cache.txz.part-* | python3 -c '
import sys, tarfile
tarfile.open(fileobj=sys.stdin.buffer, mode="r|xz").extractall(sys.argv[1], filter="tar")' "$HOME/.cache" &&
    touch "$HOME/.cache/hx_warp_cache_unpacked"
fi
export PYTHONPATH=$HX_SITE:$PWD PYTHONUNBUFFERED=1
set +e
