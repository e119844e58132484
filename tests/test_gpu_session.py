"""scripts/gpu_session.sh packs a GPU session's results into the few files the device tool brings back."""

import io
import os
import subprocess
import tarfile

from conftest import REPO


def _names(data: bytes) -> set[str]:
    with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
        return {m.name.lstrip("./") for m in tar.getmembers() if m.isfile()}


def test_pack_sends_small_files_newest_checkpoints_traces_and_kernel_cache(tmp_path):
    hx, out, home = tmp_path / "hx", tmp_path / "out", tmp_path / "home"
    run = hx / "study" / "train" / "flat" / "centralized_s0"
    run.mkdir(parents=True)
    for name in ("model_5.pt", "model_50.pt", "model_157.pt", "events.out.tfevents.1"):
        (run / name).write_bytes(b"x" * 100)
    (run / "progress.csv").write_text("iteration\n1\n")
    (hx / "bench").mkdir()
    (hx / "bench" / "profile_centralized_trace.json.gz").write_bytes(b"trace")
    (hx / "logs").mkdir()
    (hx / "logs" / "study.log").write_text("done\n")
    (home / ".cache" / "warp").mkdir(parents=True)
    (home / ".cache" / "warp" / "kernel.o").write_bytes(os.urandom(1000))

    env = dict(os.environ, HX=str(hx), OUT=str(out), HOME=str(home))
    result = subprocess.run(["bash", str(REPO / "scripts" / "gpu_session.sh"), "wait", "1"], env=env, cwd=REPO,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr

    small = _names((out / "hx_small.tgz").read_bytes())
    assert {"study/train/flat/centralized_s0/progress.csv", "logs/study.log"} <= small
    assert not any(n.endswith((".pt", ".gz")) or "tfevents" in n for n in small)
    assert _names((out / "hx_traces.tgz").read_bytes()) == {"bench/profile_centralized_trace.json.gz"}
    checkpoints = b"".join(p.read_bytes() for p in sorted(out.glob("hx_ckpt.tgz.part-*")))
    assert _names(checkpoints) == {"study/train/flat/centralized_s0/model_157.pt"}  # the newest only, by number
    cache = b"".join(p.read_bytes() for p in sorted(out.glob("warp_cache.tgz.part-*")))
    assert _names(cache) == {"warp/kernel.o"}
