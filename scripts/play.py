"""Run a trained controller, export the rollouts and a viewable animation, and export the policy.

    python scripts/play.py checkpoint=logs/hexapod_flat/<run>/model_208.pt
    python scripts/play.py checkpoint=... terrain=rough_010 episodes=4 steps=500 device=cpu

Writes, next to the checkpoint's run:
  rollouts/<checkpoint>_<terrain>.npz   per step: time, joint positions/velocities, body poses, foot contacts,
                                        actions, rewards, dones; plus joint, body and leg names
  rollouts/<checkpoint>_<terrain>.gif   the first robot, rendered headless
  rollouts/<checkpoint>_<terrain>.usda  all robots through Newton's USD viewer (open in usdview / Omniverse)
  exported/<checkpoint>_policy.pt, .onnx, _spec.json   TorchScript, ONNX (self-contained, batch 1) and the
                                        observation/action spec (which names the checkpoint): one set per checkpoint,
                                        so playing another keeps these
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.checkpoints import read_checkpoint  # noqa: E402
from hexnewton.cli import bool_arg, run_cli, split_script_args  # noqa: E402
from hexnewton.config import dotted_overrides  # noqa: E402
from hexnewton.errors import ConfigError  # noqa: E402
from hexnewton.evaluation import config_from_checkpoint, load_policy, run_episodes, summarize  # noqa: E402
from hexnewton.layout import leg_input_indices  # noqa: E402
from hexnewton.render import render_gif  # noqa: E402
from hexnewton.robot import JOINT_NAMES, LEG_NAMES, joint_command_signs  # noqa: E402
from hexnewton.run_dirs import atomic_write_text  # noqa: E402

DEFAULTS = {"checkpoint": None, "terrain": "flat", "episodes": 2, "steps": None, "device": "cpu", "gif": "true",
            "usd": "true", "stochastic": "false", "seed": 0, "arch": None}


def policy_spec(env, cfg) -> dict:
    layout = env.layout
    return {
        "observation": {"dim": layout.dim, "slices": {k: [v.start, v.stop] for k, v in layout.slices.items()},
                        "segment_frame": cfg.env.segment_frame, "leg_order": list(LEG_NAMES),
                        "leg_inputs": dict(zip(LEG_NAMES, leg_input_indices(layout, cfg.graph))) if cfg.arch == "decentralized" else None},
        "action": {"dim": env.num_actions, "joint_order": list(JOINT_NAMES), "mode": cfg.env.action_mode,
                   "clip": cfg.env.action_clip, "torque_limit_Nm": cfg.env.torque_limit,
                   "position_scale_rad": cfg.env.position_scale, "command_sign": joint_command_signs(),
                   "default_pose_rad": env.default_q.tolist()},
        "control_rate_hz": 1.0 / env.control_dt,
        "arch": cfg.arch, "graph": cfg.graph, "mode": cfg.mode,
    }


def inline_onnx_weights(path: Path) -> None:
    """Make an ONNX file self-contained: torch's exporter may put the weights in ``<name>.data`` beside it, which the
    file then needs wherever it goes; here they move into the file (a policy's few hundred kB) and the .data goes.
    The exported batch stays 1 (one observation at a time, as a robot runs it)."""
    import onnx

    model = onnx.load(str(path))  # reads the external data beside it
    onnx.save_model(model, str(path), save_as_external_data=False)
    Path(f"{path}.data").unlink(missing_ok=True)


def record_usd(path: Path, env):
    """A per-step hook that logs every robot's state to a USD stage."""
    import newton.viewer

    viewer = newton.viewer.ViewerUSD(str(path), fps=int(round(1.0 / env.control_dt)), num_frames=None)
    viewer.set_model(env.model)
    viewer.set_world_offsets((0.0, 0.6, 0.0))
    clock = {"t": 0.0}

    def log(env_):
        viewer.begin_frame(clock["t"])
        viewer.log_state(env_.state_0)
        viewer.end_frame()
        clock["t"] += env_.control_dt

    return viewer, log


def main(argv: list[str]) -> int:
    args, overrides = split_script_args(argv, DEFAULTS)
    if "checkpoint" not in args:
        raise ConfigError("checkpoint=<path to model_N.pt> is required")
    checkpoint = Path(args["checkpoint"])
    episodes = int(args["episodes"])
    if episodes <= 0:
        raise ConfigError(f"episodes must be positive, got {episodes}")
    usd, gif, stochastic = (bool_arg(args, key) for key in ("usd", "gif", "stochastic"))
    extra = dotted_overrides(overrides)
    if "arch" in args:
        extra["arch"] = args["arch"]
    cfg = config_from_checkpoint(checkpoint, {"terrain": args["terrain"], "num_envs": episodes, "device": args["device"],
                                              "seed": int(args["seed"]), **extra})
    env, runner, policy = load_policy(checkpoint, cfg)
    run_dir = checkpoint.parent
    out = run_dir / "rollouts"
    out.mkdir(exist_ok=True)
    stem = f"{checkpoint.stem}_{args['terrain']}"
    viewer, hook = (None, None)
    if usd:
        viewer, hook = record_usd(out / f"{stem}.usda", env)
    steps = int(args["steps"]) if args.get("steps") else None
    results, rollout = run_episodes(env, policy, stochastic=stochastic, record=True, on_step=hook, max_steps=steps)
    if viewer is not None:
        viewer.close()
    arrays = rollout.arrays()
    np.savez_compressed(out / f"{stem}.npz", **arrays, joint_names=np.array(JOINT_NAMES), body_names=np.array(env.body_names()),
                        leg_names=np.array(LEG_NAMES), control_dt=env.control_dt, episode_return=results["return"],
                        episode_length=results["length"], end_reason=results["end_reason"])
    if gif:
        geo = env._np_geometry
        render_gif(out / f"{stem}.gif", arrays["body_poses"][:, 0], geo["segment_body"], geo["foot_offset"],
                   np.array([float(v) for v in env.geometry.body_half_extents]), env.control_dt,
                   foot_contacts=arrays["foot_contacts"][:, 0],
                   terrain_height=None if env.terrain.is_plane else env.terrain_height, title=f"{cfg.arch} on {args['terrain']}")
    exported = run_dir / "exported"
    runner.export_policy_to_jit(str(exported), f"{checkpoint.stem}_policy.pt")
    runner.export_policy_to_onnx(str(exported), f"{checkpoint.stem}_policy.onnx")
    inline_onnx_weights(exported / f"{checkpoint.stem}_policy.onnx")
    spec = {"checkpoint": str(checkpoint), "checkpoint_iteration": int(read_checkpoint(checkpoint)["iter"]),
            **policy_spec(env, cfg)}
    atomic_write_text(exported / f"{checkpoint.stem}_policy_spec.json", json.dumps(spec, indent=1))
    s = summarize(results)
    print(f"played {episodes} episodes on {args['terrain']}: return {s['mean_return']:.2f}, v {s['mean_forward_velocity']:+.3f} m/s, "
          f"falls {s['falls']} | rollouts in {out} | policy in {exported}")
    return 0


if __name__ == "__main__":
    run_cli(main)
