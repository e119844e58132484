"""Run a trained controller, export the rollouts, a viewable animation, a gait diagram, and the policy.

    python scripts/play.py checkpoint=logs/hexapod_flat/<run>/model_208.pt
    python scripts/play.py checkpoint=... terrain=rough_010 episodes=4 steps=500 device=cpu
    python scripts/play.py checkpoint=... terrain=stairs plugins=my_terrains.py env.terrain.params.step_height=0.04

Writes into out= (default: the checkpoint's run directory; for a run among the repository's committed results,
logs/from_results/<its path>, so that nothing git tracks changes):
  rollouts/<checkpoint>_<terrain>.npz   per step: time, joint positions/velocities, body poses, foot contacts,
                                        actions, rewards, dones; plus joint, body and leg names
  rollouts/<checkpoint>_<terrain>.gif   the first robot, rendered headless, in real time
  rollouts/<checkpoint>_<terrain>_gait.png  the first robot's gait diagram: foot contacts over time, a row per leg
  rollouts/<checkpoint>_<terrain>.usda  all robots through Newton's USD viewer (open in usdview / Omniverse)
  exported/<checkpoint>_policy.pt, .onnx, _spec.json   TorchScript, ONNX (one file, any batch size; checked against
                                        TorchScript on a batch) and the observation/action spec (which names the
                                        checkpoint): one set per checkpoint, so playing another keeps these
terrain= takes a named evaluation terrain (tasks/eval_terrains.yaml) or any registered terrain, one of your own with
env.terrain.module=<module or .py file that registers it>; env.terrain.params.<name>=<value> sets its parameters.
Further dotted keys (env.episode_length=200) override the checkpoint's config.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import Option, parse_options, run_cli  # noqa: E402
from hexnewton.config import CONFIG_KEYS, EVAL_INIT_JOINT_NOISE  # noqa: E402
from hexnewton.layout import leg_input_indices  # noqa: E402
from hexnewton.robot import JOINT_NAMES, LEG_NAMES, joint_command_signs  # noqa: E402

OPTIONS = [
    Option("checkpoint", str, None, "a model_<N>.pt of a training run", required=True),
    Option("terrain", str, "flat", "a named evaluation terrain or a registered terrain (see above)"),
    Option("episodes", int, 2, "robots played side by side, one episode each", minimum=1),
    Option("steps", int, None, "control steps at most (unset: the episode length)", minimum=1),
    Option("device", str, "auto", "auto (cuda where available, else cpu), cpu, cuda or cuda:N"),
    Option(
        "joint_noise",
        float,
        EVAL_INIT_JOINT_NOISE,
        "[rad] each robot starts with every joint moved by up to this much (0: all robots start alike)",
        minimum=0,
    ),
    Option("stochastic", bool, False, "actions drawn from the policy's Gaussian instead of its mean"),
    Option("seed", int, 0, "seed of the starts and of stochastic actions", minimum=0),
    Option("gif", bool, True, "write the GIF animation"),
    Option("usd", bool, True, "write the USD stage"),
    Option("gait", bool, True, "write the gait diagram"),
    Option("arch", str, None, "refuse a checkpoint of another architecture", choices=("centralized", "decentralized")),
    Option("out", str, None, "the folder for rollouts/ and exported/ (unset: see above)"),
    Option("verbose", bool, False, "print rsl-rl's model summary while loading"),
]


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
    args, overrides = parse_options(argv, OPTIONS, CONFIG_KEYS)
    checkpoint = Path(args["checkpoint"])
    import json

    import numpy as np

    from hexnewton.config import dotted_overrides, resolve_device
    from hexnewton.evaluation.episodes import config_from_checkpoint, load_policy, run_episodes, summarize
    from hexnewton.evaluation.export import export_policy
    from hexnewton.evaluation.render import render_gif
    from hexnewton.rl import training
    from hexnewton.rl.checkpoints import read_checkpoint
    from hexnewton.run_dirs import atomic_write_text, outputs_beside
    from hexnewton.study.plots import plot_gait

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


if __name__ == "__main__":
    run_cli(main, OPTIONS)
