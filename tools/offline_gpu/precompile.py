"""Here, on the CPU: compile the CUDA kernels a GPU host will load, ahead of time, so its first run on the GPU
does not spend its time compiling them (the first build on a fresh machine took 115 s on an H200).

    python tools/offline_gpu/precompile.py          # -> .gpu/warp_cache/warp_cache.txz.part-* (carried to the GPU)
    python tools/offline_gpu/precompile.py arch=90 envs=2 out=.gpu/warp_cache from_gpu=.gpu/warp_cache_from_gpu

Warp names every compiled module by a hash of its kernels and options; that hash does not depend on the
device, so a CUDA binary compiled here with Warp's NVRTC (no GPU or driver needed) is what the GPU machine
looks up in its kernel cache. This script steps the environment on the CPU (flat ground, a height field, and one
with sorted contacts: the kinds of terrain contact the GPU runs build) and, each time Warp loads a module for the
CPU, also compiles it for ``sm_<arch>`` (90: H100 and H200) with the block size the same launch would have on CUDA
(Warp's CPU launches use one thread per block). The CUDA binaries and their metadata are packed in 15 MiB
parts in the form ``tools/offline_gpu/install.sh`` unpacks.

Not everything can be had here: MuJoCo Warp picks some kernels and block sizes by device (CPU fallbacks with one thread
per block, its broadphase's block size from the world count, graph-conditional solver loops only on CUDA), and MathDx's
tile Cholesky kernels do not compile without a GPU. Those the GPU compiles, as before: a cache entry is found by its
hash, so it can be missing but not wrong. Once a GPU machine has compiled them, its cache comes back with
``tools/offline_gpu/phases.sh wait`` (``warp_cache.tgz``); kept in ``.gpu/warp_cache_from_gpu/`` (``from_gpu``), its
binaries and metadata of this Warp version (CUDA ``.cubin``, the GPU host's CPU ``.o``) are packed too. On a fresh H100
the first 30 x 1024-env rough-ground process took 189 s with the CPU-built cache alone (18 modules compiled there), 54 s
with the GPU-built one and 42 s with everything compiled already (the same machine's second). xz packs the union of both
(1.8 MB for the study's tasks) smaller than gzip packed the CPU-built part alone (2.7 MB).
"""

from __future__ import annotations

import io
import lzma
import sys
import tarfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from hexnewton.cli import Option, parse_options, run_cli  # noqa: E402

OPTIONS = [
    Option("arch", int, 90, "the CUDA architecture to compile for (sm_<arch>: 90 for H100 and H200)", minimum=1),
    Option("envs", int, 2, "envs of each task stepped here to load its kernels", minimum=1),
    Option("steps", int, 3, "control steps of each", minimum=1),
    Option("out", str, ".gpu/warp_cache", "the folder of the packed cache parts"),
    Option("from_gpu", str, ".gpu/warp_cache_from_gpu", "kernel binaries a GPU machine built, packed with these"),
    Option("part_mib", int, 15, "[MiB] the size of one part", minimum=1),
    Option("verbose", bool, False, "list every module compiled"),
]
CUDA_DEFAULT_BLOCK_DIM = 256  # what a CUDA launch without block_dim gets (warp._src.context._resolve_launch_block_dim)


def compile_cuda_beside_cpu_loads(arch: int) -> tuple[list[tuple[str, int, bool]], list[tuple[str, str]]]:
    """Make every CPU module load also compile that module for ``sm_<arch>``. Returns the two lists it fills as
    modules are loaded: (module name, CUDA block size, compiled now rather than found in the cache) and
    (module name, error) for modules that could not be compiled here."""
    import warp as wp
    from warp._src import context

    compiled: list[tuple[str, int, bool]] = []
    failed: list[tuple[str, str]] = []
    done: set[tuple[str, bytes, int]] = set()
    requested = {"block_dim": None}
    resolve_block_dim = context._resolve_launch_block_dim
    load = context.Module.load

    def remember_requested(device, block_dim):
        if device.is_cpu:
            requested["block_dim"] = block_dim
        return resolve_block_dim(device, block_dim)

    def load_and_compile_for_cuda(module, device, block_dim=None, *args, **kwargs):
        result = load(module, device, block_dim, *args, **kwargs)
        if context.runtime.get_device(device).is_cpu:
            wanted = requested["block_dim"]
            requested["block_dim"] = None
            cuda_block_dim = wanted if wanted is not None and wanted > 0 else CUDA_DEFAULT_BLOCK_DIM
            key = (module.name, module.get_module_hash(cuda_block_dim), cuda_block_dim)
            if key not in done:
                done.add(key)
                try:
                    fresh = module._compile(None, output_arch=arch, options=module.resolved_options[cuda_block_dim])
                    compiled.append((module.name, cuda_block_dim, fresh))
                except Exception as err:  # e.g. MathDx's LTO kernels, which need a GPU here: compiled there
                    failed.append((module.name, f"{type(err).__name__}: {str(err).splitlines()[-1][:160]}"))
        return result

    context._resolve_launch_block_dim = remember_requested
    context.Module.load = load_and_compile_for_cuda
    wp.init()
    return compiled, failed


def step_environments(envs: int, steps: int) -> None:
    """Build and step the environment on flat ground, on a height field (the closed-form leg contacts, the default),
    on a height field with sorted contacts as evaluations run it, with Newton's contacts for the legs too, and the
    paper tasks (the drop reset, the catch plane, elliptic friction cones, both constraint Jacobians) as they train and
    evaluate, the scaled flat task with the sparse Jacobian, and the flat paper task with MuJoCo Warp's
    conjugate-gradient solver, whose kernels are modules of their own (each: reset, random actions)."""
    import torch

    from hexnewton.config import load_config
    from hexnewton.sim.env import HexapodEnv

    for overrides in (
        ["task=hexapod_flat"],
        ["task=hexapod_rough"],
        ["task=hexapod_rough", "env.solver.sorted_contacts=true"],
        ["task=hexapod_rough", "env.solver.leg_contacts=newton"],
        ["task=hexapod_flat_paper"],
        ["task=hexapod_rough_paper"],
        ["task=hexapod_rough_paper", "env.solver.sorted_contacts=true"],
        ["task=hexapod_flat_paper", "env.solver.solver=cg"],  # the phases solver_cg and solver_cg_converged
        # the paper tasks take the sparse Jacobian; the dense one for the phase jacobian and for controllers trained
        # with it (configs that leave it at auto: dense for this robot)
        ["task=hexapod_flat_paper", "env.solver.jacobian=dense"],
        ["task=hexapod_rough_paper", "env.solver.jacobian=dense"],
        ["task=hexapod_flat", "env.solver.jacobian=sparse"],  # the phase sparse_profile
    ):
        cfg = load_config([*overrides, "device=cpu"])
        env = HexapodEnv(cfg.env, envs, device="cpu", seed=0)
        for _ in range(steps):
            env.step(torch.rand(envs, env.num_actions) * 2 - 1)
        del env


def step_differentiable(envs: int) -> None:
    """The differentiable robot (Featherstone, Newton's collision pipeline, the tapes' adjoints) as SHAC, the
    coupling and the differentiable benchmark use it: two control steps forward and backward through its
    observation and reward (the substep does not change the kernels)."""
    import torch

    from hexnewton.config import load_config
    from hexnewton.sim.differentiable import DifferentiableCfg, DifferentiableHexapod

    cfg = load_config(["task=hexapod_flat", "device=cpu"])
    sim = DifferentiableHexapod(cfg.env, envs, device="cpu", cfg=DifferentiableCfg(substep=cfg.env.physics_dt))
    q, qd = sim.initial_state()
    body_q, last = sim.body_poses(q), torch.zeros(envs, 18)
    total = torch.zeros(envs)
    for _ in range(2):
        actions = torch.tanh(sim.observe(body_q, last)[:, :18] + torch.randn(envs, 18)).requires_grad_(True)
        q, qd, body_q, body_qd = sim.step(q, qd, actions)
        total = total + sim.reward(body_q, body_qd, actions, last)
        last = actions
    total.sum().backward()


def gpu_built_binaries(parts_dir: Path, version: str) -> dict[str, bytes]:
    """The binaries and metadata (``.cubin``, ``.o``, ``.meta``) of Warp ``version`` in a kernel cache brought back
    from a GPU machine (``parts_dir``: a ``phases.sh wait``'s ``warp_cache.tgz``, whole or as ``.part-*``), by
    name in the pack (``warp/<version>/<module>/<file>``); {} when ``parts_dir`` holds none. Sources and MathDx's LTO
    inputs are left out: a module whose binary is cached is not compiled again."""
    parts = sorted(parts_dir.glob("warp_cache.tgz")) or sorted(parts_dir.glob("warp_cache.tgz.part-*"))
    if not parts:
        return {}
    found = {}
    with tarfile.open(fileobj=io.BytesIO(b"".join(p.read_bytes() for p in parts)), mode="r:gz") as tar:
        for member in tar.getmembers():
            path = Path(member.name)
            if (
                member.isfile()
                and len(path.parts) == 4
                and path.parts[:2] == ("warp", version)
                and path.parts[2] != "lto"
                and path.suffix in (".cubin", ".o", ".meta")
            ):
                found[path.as_posix()] = tar.extractfile(member).read()
    return found


def pack_cuda_binaries(
    cache_dir: Path, arch: int, out: Path, part_bytes: int, from_gpu: dict[str, bytes] | None = None
) -> int:
    """Tar the module directories that hold ``sm_<arch>`` binaries (binaries and metadata, no sources) as
    ``warp/<version>/...``, with the entries of ``from_gpu`` (``gpu_built_binaries``) that these lack, xz-compressed,
    and split it into parts; returns the number of modules packed."""
    modules = sorted({p.parent for p in cache_dir.glob(f"*/*.sm{arch}*.cubin")})
    entries = {
        f"warp/{cache_dir.name}/{directory.name}/{f.name}": f.read_bytes()
        for directory in modules
        for f in sorted(directory.iterdir())
        if f.suffix in (".cubin", ".meta")
    }
    for name, data in (from_gpu or {}).items():
        entries.setdefault(name, data)
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:xz", preset=9 | lzma.PRESET_EXTREME) as tar:
        for name in sorted(entries):
            info = tarfile.TarInfo(name)
            info.size = len(entries[name])
            tar.addfile(info, io.BytesIO(entries[name]))
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("warp_cache.t*z.part-*"):  # this pack's parts, and .tgz ones of an older pack
        old.unlink()
    data = buffer.getvalue()
    for i in range(0, len(data), part_bytes):
        (out / f"warp_cache.txz.part-{i // part_bytes:02d}").write_bytes(data[i : i + part_bytes])
    return len({name.rsplit("/", 1)[0] for name in entries})


def main(argv: list[str]) -> int:
    own, _ = parse_options(argv, OPTIONS)
    arch = own["arch"]
    started = time.perf_counter()
    compiled, failed = compile_cuda_beside_cpu_loads(arch)
    step_environments(own["envs"], own["steps"])
    step_differentiable(own["envs"])
    import warp as wp

    cache_dir = Path(wp.config.kernel_cache_dir)
    from_gpu = gpu_built_binaries(Path(own["from_gpu"]), cache_dir.name)
    count = pack_cuda_binaries(cache_dir, arch, Path(own["out"]), own["part_mib"] * 2**20, from_gpu)
    size = sum(p.stat().st_size for p in Path(own["out"]).glob("warp_cache.txz.part-*"))
    for name, error in failed:
        print(f"not compiled here (the GPU compiles it): {name}: {error}")
    fresh = sum(1 for *_, now in compiled if now)
    if own["verbose"]:
        for name, block_dim, now in compiled:
            print(f"  {name} block_dim={block_dim}: {'compiled' if now else 'cached'}")
    print(
        f"{len(compiled)} module variants for sm_{arch} ({fresh} compiled now, {len(compiled) - fresh} found in the "
        f"cache); {count} modules packed ({size / 2**20:.1f} MiB, {len(from_gpu)} files from {own['from_gpu']}) "
        f"into {own['out']} in "
        f"{time.perf_counter() - started:.0f} s"
    )
    return 0


if __name__ == "__main__":
    run_cli(main, OPTIONS)
