"""On a CUDA machine: where the compiled PPO update leaves the uncompiled one, per architecture and way of running.

    python tools/offline_gpu/compiled_update_check.py out=/tmp/hx/bench/compiled_update_check.json [device=cpu] \
        [archs=decentralized,centralized] [ways=inductor_captured,...]

It needs torch, rsl-rl and hexnewton's policies, not the simulator (no Warp or Newton).

For each architecture, one learner of the GPU test's shape (256 dummy envs, 3 epochs x 1 minibatch) and an eager,
uncompiled twin get the same rollouts for 4 updates; the compiled one runs as

- ``inductor_eager``: torch.compile with Inductor (Triton kernels), not captured;
- ``aot_eager_captured``: Dynamo's trace and AOTAutograd's graph without Inductor's code generation, captured as a CUDA
  graph;
- ``inductor_captured``: Inductor, captured (what ``ppo.compile_update=true`` with ``ppo.cuda_graph_update`` runs);
- ``inductor_captured_contiguous_params``: the same with each parameter passed as a contiguous copy (the update's
  parameters are strided views of one buffer; the decentralized controller's are not contiguous per learner);
- ``inductor_captured_fixed_schedule``: Inductor, captured, with a constant learning rate (ppo.schedule=fixed, as the
  paper profile trains). The other ways use the KL-adaptive rate, which is multiplied or divided by 1.5 where an
  epoch's KL crosses a threshold: a rounding difference near a threshold changes the rate itself, and the
  decentralized controller's rate follows the largest of six legs' KLs.

Per update it records the losses and learning rates of both and the largest parameter difference relative to how
far the twin's parameters moved, so that a mismatch can be put on Inductor's kernels, on the trace, on the capture,
on the strided parameters or on the adaptive rate's thresholds.
"""

import copy
import functools
import json
import sys
import time
import warnings
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

from test_batched_update import collect_each, params_of  # noqa: E402
from test_policies import DummyHexEnv, runner_for  # noqa: E402

from hexnewton.rl.batched_update import BatchedUpdate  # noqa: E402

WAYS = {  # name: (torch.compile's backend, captured as a CUDA graph, contiguous parameter copies, ppo.schedule)
    "inductor_eager": ("inductor", False, False, "adaptive"),
    "aot_eager_captured": ("aot_eager", True, False, "adaptive"),
    "inductor_captured": ("inductor", True, False, "adaptive"),
    "inductor_captured_contiguous_params": ("inductor", True, True, "adaptive"),
    "inductor_captured_fixed_schedule": ("inductor", True, False, "fixed"),
}


def compare(
    arch: str, backend: str, captured: bool, contiguous: bool, schedule: str, device: str, updates: int = 4
) -> list[dict]:
    torch.manual_seed(0)
    runner = runner_for(
        arch,
        "ippo",
        DummyHexEnv(num_envs=256, device=device),
        device=device,
        num_learning_epochs=3,
        num_mini_batches=1,
        schedule=schedule,
    )
    twin = copy.deepcopy(runner)
    compile_fn, torch.compile = torch.compile, functools.partial(torch.compile, backend=backend)
    try:
        update = BatchedUpdate([runner.alg], cuda_graph=captured, compile_loss=True)
    finally:
        torch.compile = compile_fn
    if contiguous:
        grads_of = update.grads_of
        update.grads_of = lambda params, batch: grads_of({k: v.contiguous() for k, v in params.items()}, batch)
    reference = BatchedUpdate([twin.alg])
    initial, rows = params_of(twin), []
    for it in range(updates):
        collect_each([runner, twin], seed=it)
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # a compile that fails would warn and run uncompiled
            got = update()[0]
        want = reference()[0]
        moved = max((y - y0).abs().max().item() for y, y0 in zip(params_of(twin), initial))
        apart = max((x - y).abs().max().item() for x, y in zip(params_of(runner), params_of(twin)))
        rows.append(
            {
                "update": it,
                "losses": {k: [float(got[k]), float(want[k])] for k in want},
                "learning_rate": [runner.alg.learning_rate, twin.alg.learning_rate],
                "largest_parameter_difference": apart,
                "twin_moved_at_most": moved,
            }
        )
    return rows


def main(argv: list[str]) -> int:
    args = dict(a.split("=", 1) for a in argv)
    out, device = Path(args.get("out", "compiled_update_check.json")), args.get("device", "cuda")
    archs = args.get("archs", "decentralized,centralized").split(",")
    ways = args.get("ways", ",".join(WAYS)).split(",")
    unknown = sorted(set(ways) - set(WAYS))
    if unknown:
        print(f"unknown ways {unknown}; accepted: {list(WAYS)}", file=sys.stderr)
        return 2
    name = torch.cuda.get_device_name() if device == "cuda" else "cpu"
    record = {"device": name, "torch": torch.__version__, "date": time.strftime("%Y-%m-%d")}
    out.parent.mkdir(parents=True, exist_ok=True)
    for arch in archs:
        for way in ways:
            try:
                record[f"{arch}/{way}"] = compare(arch, *WAYS[way], device)
            except Exception as error:  # a diagnosis: record what failed and go on with the next way
                record[f"{arch}/{way}"] = f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"
            print(arch, way, json.dumps(record[f"{arch}/{way}"])[:400], flush=True)
            out.write_text(json.dumps(record, indent=1))  # after each way, so that a cut-off run keeps what it did
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
