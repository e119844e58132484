"""Playing a checkpoint: rollouts to .npz, a GIF, a gait diagram and a USD stage, and the policy exported
(``scripts/play.py`` is its command line)."""

from __future__ import annotations

from pathlib import Path

from hexnewton.cli import parse_options
from hexnewton.config import CONFIG_KEYS
from hexnewton.evaluation.options import PLAY_OPTIONS
from hexnewton.layout import leg_input_indices
from hexnewton.robot import JOINT_NAMES, LEG_NAMES, joint_command_signs


def policy_spec(env, cfg) -> dict:
    layout = env.layout
    return {
        "observation": {
            "dim": layout.dim,
            "slices": {k: [v.start, v.stop] for k, v in layout.slices.items()},
            "segment_frame": cfg.env.segment_frame,
            "leg_order": list(LEG_NAMES),
            "leg_inputs": dict(zip(LEG_NAMES, leg_input_indices(layout, cfg.graph)))
            if cfg.arch == "decentralized"
            else None,
        },
        "action": {
            "dim": env.num_actions,
            "joint_order": list(JOINT_NAMES),
            "mode": cfg.env.action_mode,
            "clip": cfg.env.action_clip,
            "torque_limit_Nm": cfg.env.torque_limit,
            "position_scale_rad": cfg.env.position_scale,
            "command_sign": joint_command_signs(),
            "default_pose_rad": env.default_q.tolist(),
        },
        "control_rate_hz": 1.0 / env.control_dt,
        "arch": cfg.arch,
        "graph": cfg.graph,
        "mode": cfg.mode,
    }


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
    args, overrides = parse_options(argv, PLAY_OPTIONS, CONFIG_KEYS)
    checkpoint = Path(args["checkpoint"])
    import json

    import numpy as np

    from hexnewton.config import dotted_overrides, resolve_device
    from hexnewton.evaluation.episodes import config_from_checkpoint, load_policy, run_episodes, summarize
    from hexnewton.evaluation.export import export_policy
    from hexnewton.evaluation.render import plot_gait, render_gif
    from hexnewton.rl import training
    from hexnewton.rl.checkpoints import read_checkpoint
    from hexnewton.run_dirs import atomic_write_text, outputs_beside

    training.PRINT_MODELS = args["verbose"]
    episodes = args["episodes"]
    extra = dotted_overrides(overrides)
    if args["arch"] is not None:
        extra["arch"] = args["arch"]
    cfg = config_from_checkpoint(
        checkpoint,
        {
            "terrain": args["terrain"],
            "num_envs": episodes,
            "device": resolve_device(args["device"]),
            "seed": args["seed"],
            "env.init_joint_noise": args["joint_noise"],
            **extra,
        },
    )
    print(f"building {episodes} robots on {args['terrain']} ({cfg.device}) ...", flush=True)
    env, runner, policy = load_policy(checkpoint, cfg)
    run_dir = Path(args["out"]) if args["out"] else outputs_beside(checkpoint.parent)
    out = run_dir / "rollouts"
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{checkpoint.stem}_{args['terrain']}"
    viewer, hook = (None, None)
    if args["usd"]:
        viewer, hook = record_usd(out / f"{stem}.usda", env)
    print(f"playing up to {args['steps'] or env.max_episode_length} control steps ...", flush=True)
    results, rollout = run_episodes(
        env,
        policy,
        stochastic=args["stochastic"],
        record=True,
        on_step=hook,
        max_steps=args["steps"],
        progress_every=128,
    )
    if viewer is not None:
        viewer.close()
    arrays = rollout.arrays()
    np.savez_compressed(
        out / f"{stem}.npz",
        **arrays,
        joint_names=np.array(JOINT_NAMES),
        body_names=np.array(env.body_names()),
        leg_names=np.array(LEG_NAMES),
        control_dt=env.control_dt,
        episode_return=results["return"],
        episode_length=results["length"],
        end_reason=results["end_reason"],
    )
    title = f"{cfg.arch} on {args['terrain']}"
    if args["gait"]:
        plot_gait(
            arrays["foot_contacts"][:, 0],
            env.control_dt,
            list(LEG_NAMES),
            out / f"{stem}_gait.png",
            title=f"{title}: foot contacts (dark) per leg, duty factor on the right",
        )
    if args["gif"]:
        print("rendering the GIF ...", flush=True)
        geo = env._np_geometry
        render_gif(
            out / f"{stem}.gif",
            arrays["body_poses"][:, 0],
            geo["segment_body"],
            geo["foot_offset"],
            np.array([float(v) for v in env.geometry.body_half_extents]),
            env.control_dt,
            foot_contacts=arrays["foot_contacts"][:, 0],
            terrain_height=None if env.terrain.is_plane else env.terrain_height,
            title=title,
        )
    exported = run_dir / "exported"
    _, _, difference = export_policy(runner.alg.get_policy(), exported, f"{checkpoint.stem}_policy")
    spec = {
        "checkpoint": str(checkpoint),
        "checkpoint_iteration": int(read_checkpoint(checkpoint)["iter"]),
        "onnx_batch": "any (axis 0 of obs and actions)",
        "onnx_vs_torchscript_max_difference": difference,
        **policy_spec(env, cfg),
    }
    atomic_write_text(exported / f"{checkpoint.stem}_policy_spec.json", json.dumps(spec, indent=1))
    s = summarize(results)
    print(
        f"played {episodes} episodes on {args['terrain']}: return {s['mean_return']:.2f}, v "
        f"{s['mean_forward_velocity']:+.3f} m/s, "
        f"falls {s['falls']} | rollouts in {out} | policy in {exported}"
    )
    return 0
