"""How strongly the legs are coupled: for a trained controller, the 6 x 7 matrix of how each leg's actions move each
leg's stroke (and the body's progress) over a short horizon, by gradients through the differentiable robot
(:mod:`hexnewton.sim.differentiable`), averaged over states from the controller's own episodes.

Entry (i, j) is the root-mean-square, over the states, of the norm of d(stroke_j)/d(actions of leg i) [m per unit
action]: leg i's three actions at every control step of the horizon, each disturbed by an additive term whose
gradient is taken at zero. A leg's stroke is how far its foot moved backward relative to the base, along the base's
x axis, over the horizon [m] (a planted foot's stroke is what it pushes the body forward by); column 6 is the base's
forward progress [m]. ``closed_loop``: the controller sees the disturbed robot and acts on it (the coupling through
the body and through the controller's inputs); otherwise its actions are those of the undisturbed rollout (the
coupling through the body alone).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from hexnewton.errors import ConfigError
from hexnewton.robot import JOINT_NAMES, LEG_NAMES
from hexnewton.sim.differentiable import DifferentiableHexapod
from hexnewton.sim.geometry import rotate_vectors, transform_point

OUTPUTS = (*LEG_NAMES, "body")
"""The matrix's columns: the six legs' strokes, then the base's forward progress."""


def strokes(sim: DifferentiableHexapod, body_q: torch.Tensor) -> torch.Tensor:
    """(envs, 6) each foot's position along the base's x axis [m], relative to the base (differentiable)."""
    like = {"dtype": body_q.dtype, "device": body_q.device}
    base = body_q[:, 0]
    tibia = body_q[:, torch.as_tensor(sim.index.segment_body[:, 2], device=body_q.device)]
    foot = transform_point(tibia, torch.as_tensor(sim.index.foot_offset, **like))
    heading = rotate_vectors(base[:, 3:7], torch.tensor([1.0, 0.0, 0.0], **like))
    return ((foot - base[:, None, :3]) * heading[:, None, :]).sum(-1)


def coupling_matrix(
    sim: DifferentiableHexapod,
    policy: Callable[[torch.Tensor], torch.Tensor],
    joint_q: torch.Tensor,
    joint_qd: torch.Tensor,
    horizon: int,
    closed_loop: bool = True,
) -> np.ndarray:
    """(6, 7) the coupling of ``policy`` from the states (joint_q, joint_qd), one per env of ``sim`` (see the
    module's docstring)."""
    n = sim.num_envs
    disturbance = torch.zeros(horizon, n, len(JOINT_NAMES), requires_grad=True, device=joint_q.device)
    body_q = sim.body_poses(joint_q)
    start_stroke, start_x = strokes(sim, body_q), joint_q[:, 0]
    last_action = torch.zeros(n, len(JOINT_NAMES), device=joint_q.device)
    q, qd = joint_q, joint_qd
    for t in range(horizon):
        obs = sim.observe(body_q, last_action)
        actions = policy(obs) if closed_loop else policy(obs).detach()
        actions = actions + disturbance[t]
        q, qd, body_q, _ = sim.step(q, qd, actions)
        last_action = actions
    outputs = torch.cat([start_stroke - strokes(sim, body_q), (q[:, 0] - start_x)[:, None]], dim=1)  # (n, 7)
    matrix = np.zeros((len(LEG_NAMES), len(OUTPUTS)))
    for j in range(len(OUTPUTS)):
        (grad,) = torch.autograd.grad(outputs[:, j].sum(), disturbance, retain_graph=j < len(OUTPUTS) - 1)
        # JOINT_NAMES go leg by leg: (steps, envs, legs, joints of a leg); each state's norm over steps and joints
        per_state = grad.view(horizon, n, len(LEG_NAMES), -1).pow(2).sum(dim=(0, 3)).sqrt()
        matrix[:, j] = per_state.pow(2).mean(dim=0).sqrt().cpu().numpy()
    return matrix


def cross_leg_share(matrix: np.ndarray) -> float:
    """The share of the legs' strokes' response that is to other legs' actions: the off-diagonal sum of the 6 x 6
    leg block over its whole sum (0: each leg moves only its own stroke; 5/6: no leg is special)."""
    legs = np.asarray(matrix)[:, :6]
    return float((legs.sum() - np.trace(legs)) / legs.sum())


def controller_measures(record: dict) -> dict[str, float]:
    """A controller's matrices in four numbers per kind of coupling: the cross-leg share, a leg's response to its
    own actions (the leg block's mean diagonal) and the body's progress per leg (the last column's mean)."""
    out = {}
    for kind in ("closed_loop", "through_the_body"):
        matrix = np.asarray(record[kind])
        legs = matrix[:, : len(LEG_NAMES)]
        out[f"{kind}_cross_leg_share"] = cross_leg_share(matrix)
        out[f"{kind}_own_stroke"] = float(np.mean(np.diag(legs)))
        out[f"{kind}_body_progress"] = float(np.mean(matrix[:, -1]))
    return out


def by_architecture(records: list[dict]) -> dict:
    """Per measure of :func:`controller_measures`: each architecture's mean over its controllers with a 95 %
    t-interval, and the decentralized-minus-centralized difference with its bootstrap interval and Welch p."""
    from hexnewton.stats import difference_of_means, mean_interval

    measures = [controller_measures(r) for r in records]
    archs = sorted({r["arch"] for r in records})
    summary = {}
    for name in measures[0] if measures else []:
        values = {a: np.array([m[name] for m, r in zip(measures, records) if r["arch"] == a]) for a in archs}
        entry = {}
        for arch, v in values.items():
            mean, low, high = mean_interval(v)
            entry[arch] = {"controllers": len(v), "mean": mean, "low": low, "high": high}
        if {"centralized", "decentralized"} <= values.keys():
            entry["decentralized_minus_centralized"] = difference_of_means(
                values["decentralized"], values["centralized"]
            )
        summary[name] = entry
    return summary


def episode_states(checkpoint: str, states: int, warmup: int, every: int, device: str):
    """(joint_q, joint_qd) of ``states`` states of the controller's deterministic episodes on flat ground in the MuJoCo
    Warp environment, and its actor and config: ``states`` envs from the evaluation's starts (every joint moved by
    up to EVAL_INIT_JOINT_NOISE), env k's state taken after ``warmup + k * every`` control steps, so that they fall
    at different phases of the gait; an env whose episode ends before gives none."""
    from hexnewton.config import EVAL_INIT_JOINT_NOISE
    from hexnewton.evaluation.episodes import config_from_checkpoint, load_actor
    from hexnewton.sim.env import HexapodEnv

    overrides = {"terrain": "flat", "num_envs": states, "device": device, "env.init_joint_noise": EVAL_INIT_JOINT_NOISE}
    cfg = config_from_checkpoint(checkpoint, overrides)
    env = HexapodEnv(cfg.env, states, device=device, seed=0)
    obs = env.get_observations()
    actor = load_actor(checkpoint, obs, device)
    alive = torch.ones(states, dtype=torch.bool)
    taken: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
    with torch.no_grad():
        for step in range(1, warmup + every * (states - 1) + 1):
            obs, _, dones, _ = env.step(actor(obs))
            alive &= ~dones.bool().cpu()
            k, late = divmod(step - warmup, every)
            if step >= warmup and late == 0 and alive[k]:
                q = torch.as_tensor(env.state_0.joint_q.numpy()).view(states, -1)[k]
                qd = torch.as_tensor(env.state_0.joint_qd.numpy()).view(states, -1)[k]
                taken[k] = (q, qd)
    if not taken:
        raise RuntimeError(f"{checkpoint}: no episode lasted {warmup} control steps to take a state from")
    q = torch.stack([taken[k][0] for k in sorted(taken)])
    qd = torch.stack([taken[k][1] for k in sorted(taken)])
    return q.to(device), qd.to(device), actor, cfg


def main(argv: list[str]) -> int:
    import datetime
    import json

    from tensordict import TensorDict

    from hexnewton.cli import parse_options
    from hexnewton.config import device_name, resolve_device
    from hexnewton.evaluation.options import COUPLING_OPTIONS
    from hexnewton.run_dirs import atomic_write_text

    args, _ = parse_options(argv, COUPLING_OPTIONS)
    device = resolve_device(args["device"])
    checkpoints = [c for c in args["controllers"].split(",") if c]
    missing = [c for c in checkpoints if not Path(c).is_file()]
    if missing:
        raise ConfigError(f"controllers: no checkpoint file {', '.join(missing)}")
    out = Path(args["out"])
    out.mkdir(parents=True, exist_ok=True)
    records = []
    done = out / "controllers"  # one file per controller as it is measured: a rerun measures only the others
    done.mkdir(exist_ok=True)
    for checkpoint in checkpoints:
        kept = (
            done / f"{Path(checkpoint).parent.parent.name}_{Path(checkpoint).parent.name}_{Path(checkpoint).stem}.json"
        )
        settings = {k: args[k] for k in ("states", "warmup", "every", "horizon")}
        if kept.is_file():
            record = json.loads(kept.read_text())
            if record.get("settings") == settings:
                print(f"{checkpoint}: measured before ({kept})", flush=True)
                records.append(record)
                continue
        q, qd, actor, cfg = episode_states(checkpoint, args["states"], args["warmup"], args["every"], device)
        sim = DifferentiableHexapod(cfg.env, len(q), device=device)

        def policy(obs: torch.Tensor) -> torch.Tensor:
            return actor(TensorDict({"policy": obs}, batch_size=[obs.shape[0]]))

        record = {"controller": str(checkpoint), "arch": str(cfg.arch), "states": len(q), "horizon": args["horizon"]}
        for closed in (True, False):
            matrix = coupling_matrix(sim, policy, q, qd, args["horizon"], closed_loop=closed)
            kind = "closed_loop" if closed else "through_the_body"
            record[kind] = matrix.round(6).tolist()
            record[f"{kind}_cross_leg_share"] = round(cross_leg_share(matrix), 4)
            print(f"{checkpoint} ({cfg.arch}, {'closed loop' if closed else 'through the body'}):", flush=True)
            print(format_matrix(matrix), flush=True)
        record["settings"] = settings
        atomic_write_text(kept, json.dumps(record))  # a killed run leaves no half file
        records.append(record)
    architectures = by_architecture(records)
    for name, entry in architectures.items():
        parts = [
            f"{a} {e['mean']:.4f} [{e['low']:.4f}, {e['high']:.4f}] (n={e['controllers']})"
            for a, e in entry.items()
            if a != "decentralized_minus_centralized"
        ]
        diff = entry.get("decentralized_minus_centralized")
        if diff:
            parts.append(
                f"difference {diff['difference']:+.4f} [{diff['low']:+.4f}, {diff['high']:+.4f}], "
                f"Welch p {diff['welch_p']:.3g}"
            )
        print(f"{name}: " + "; ".join(parts), flush=True)
    summary = {
        "rows": "the leg whose actions are disturbed",
        "columns": list(OUTPUTS),
        "units": "m per unit action (RMS over states of the gradient's norm over the horizon's steps and the leg's "
        "3 joints)",
        "device": device_name(device),
        "date": datetime.date.today().isoformat(),
        "controllers": records,
        "architectures": architectures,
    }
    atomic_write_text(out / "coupling.json", json.dumps(summary, indent=1))
    plot(records, out / "coupling.png")
    print(f"wrote {out / 'coupling.json'} and {out / 'coupling.png'}")
    return 0


def format_matrix(matrix: np.ndarray) -> str:
    lines = ["        " + " ".join(f"{name:>8}" for name in OUTPUTS)]
    for i, row in enumerate(matrix):
        lines.append(f"{LEG_NAMES[i]:>6}  " + " ".join(f"{v:8.4f}" for v in row))
    return "\n".join(lines)


def plot(records: list[dict], path) -> None:
    """Heat maps (rows: the leg disturbed; columns: what moved), one per kind of coupling and controller; for more
    than four controllers, one per kind and architecture, of its controllers' mean matrix."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = ("closed_loop", "through_the_body")
    if len(records) > 4:
        panels = []
        for arch in sorted({r["arch"] for r in records}):
            mine = [r for r in records if r["arch"] == arch]
            mean = {k: np.mean([np.asarray(r[k]) for r in mine], axis=0).tolist() for k in kinds}
            panels.append({**mean, "title": f"{arch}, mean of {len(mine)} controllers"})
    else:
        panels = [{**r, "title": Path(r["controller"]).parent.name} for r in records]
    fig, axes = plt.subplots(len(panels), 2, figsize=(9, 3.6 * len(panels)), squeeze=False)
    top = max(max(max(row) for row in p[k]) for p in panels for k in kinds) or 1.0
    for r, panel in enumerate(panels):
        for c, kind in enumerate(kinds):
            ax = axes[r, c]
            image = ax.imshow(np.array(panel[kind]), cmap="viridis", vmin=0.0, vmax=top)
            ax.set_xticks(range(len(OUTPUTS)), OUTPUTS)
            ax.set_yticks(range(6), LEG_NAMES)
            ax.set_xlabel("the leg whose stroke moved, or the body's progress")
            ax.set_ylabel("leg disturbed")
            ax.set_title(f"{panel['title']}: {kind.replace('_', ' ')}", fontsize=9)
            fig.colorbar(image, ax=ax, shrink=0.8, label="m per unit action")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
