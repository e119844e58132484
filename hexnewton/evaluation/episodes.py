"""Running trained controllers: load a checkpoint, roll out episodes batched over envs, summarise them.

Used by ``scripts/play.py`` (few envs, recorded), ``scripts/evaluate.py`` (the paper's 100 episodes, all
in parallel) and the study.
"""

from __future__ import annotations

import csv
import io
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from hexnewton.config import (
    EVAL_INIT_JOINT_NOISE,
    EVAL_SEED,
    PerturbCfg,
    TerrainCfg,
    eval_terrain,
    evaluation_terrain_names,
    from_yaml_text,
)
from hexnewton.errors import ConfigError
from hexnewton.plugins import import_plugins, plugin_names, with_plugins
from hexnewton.rl.batched_rollout import stacked_params, vmapped_forward
from hexnewton.rl.batched_update import model_inputs
from hexnewton.rl.checkpoints import read_checkpoint
from hexnewton.rl.training import HexRunner, action_std, seed_everything
from hexnewton.robot import JOINT_NAMES
from hexnewton.run_dirs import atomic_write_text
from hexnewton.sim.env import END_REASONS, HexapodEnv
from hexnewton.sim.kernels import FALL_FLIPPED
from hexnewton.sim.scene import SORTED_CONTACTS_MAX_ENVS
from hexnewton.sim.terrains import import_terrain_module, terrain_names


def config_from_checkpoint(checkpoint: str | Path, overrides: dict | None = None) -> DictConfig:
    """The run config stored in a checkpoint, with ``overrides`` (dotted keys) applied; the evaluation
    terrain name, if given as ``terrain``, replaces the training terrain."""
    data = read_checkpoint(checkpoint)
    cfg = OmegaConf.create(OmegaConf.to_container(from_yaml_text(data["infos"]["config_yaml"], str(checkpoint))))
    overrides = dict(overrides or {})
    if "plugins" in overrides:  # beside those the run was trained with (already imported with its config)
        named = plugin_names(overrides.pop("plugins"))
        import_plugins(named)
        cfg.plugins = with_plugins(list(cfg.plugins), named)
    terrain = overrides.pop("terrain", None)
    if terrain is not None:
        cfg.env.terrain = terrain_config(terrain, overrides.get("env.terrain.module"))
    for key, value in overrides.items():
        # a terrain's parameters are the generator's to check (make_terrain), not the schema's
        if (
            not key.startswith("env.terrain.params.")
            and OmegaConf.select(cfg, key, default="__missing__") == "__missing__"
        ):
            raise ConfigError(f"unknown config key '{key}'")
        OmegaConf.update(cfg, key, value, merge=False)
    return from_yaml_text(OmegaConf.to_yaml(cfg), str(checkpoint))


def terrain_config(name: str, module: str | None = None) -> DictConfig:
    """The ground ``name`` names: a named evaluation terrain (tasks/eval_terrains.yaml), else a registered terrain
    with its default parameters (one of ``module``'s, which is imported first: a terrain of your own)."""
    if name in evaluation_terrain_names():
        return eval_terrain(name)
    import_terrain_module(module)
    if name not in terrain_names():
        raise ConfigError(
            f"unknown terrain '{name}'; evaluation terrains: {', '.join(evaluation_terrain_names())}; "
            f"registered terrains: {', '.join(terrain_names())} (a terrain of your own: "
            "plugins=<module, .py file or folder that registers it>)"
        )
    return OmegaConf.merge(OmegaConf.structured(TerrainCfg), {"name": name, "module": module})


def evaluation_config(
    checkpoint: str | Path,
    terrain: str,
    num_envs: int,
    device: str,
    joint_noise: float = EVAL_INIT_JOINT_NOISE,
    overrides: dict | None = None,
) -> DictConfig:
    """The checkpoint's config set up for evaluation episodes: ``num_envs`` of them on ``terrain``, each starting
    from the default pose perturbed by up to ``joint_noise`` [rad] per joint.

    Newton's contacts are sorted where Newton can sort them (up to SORTED_CONTACTS_MAX_ENVS envs), so that on a
    height field a controller's episodes are the same whichever other controllers share the simulator: evaluated
    alone, beside others, or in a resumed study. Perturbations are off (a controller trained with a randomized
    domain, ``env.perturb``, is evaluated on the plain one). ``overrides`` may say otherwise."""
    return config_from_checkpoint(
        checkpoint,
        {
            "env.perturb": asdict(PerturbCfg()),
            "terrain": terrain,
            "num_envs": num_envs,
            "device": device,
            "env.init_joint_noise": float(joint_noise),
            "env.solver.sorted_contacts": num_envs <= SORTED_CONTACTS_MAX_ENVS,
            **(overrides or {}),
        },
    )


def load_policy(checkpoint: str | Path, cfg: DictConfig) -> tuple[HexapodEnv, HexRunner, GroupPolicy]:
    """Env built from ``cfg`` and the checkpoint's actor on its device (architecture checked), as a
    :class:`GroupPolicy` of one: its deterministic actions are rounded as in the study's stacked evaluation, so
    ``scripts/evaluate.py`` gives a study controller's episodes."""
    seed_everything(cfg.seed)
    env = HexapodEnv(cfg.env, cfg.num_envs, device=str(cfg.device), seed=cfg.seed)
    runner = HexRunner(env, cfg, log_dir=None)
    runner.load(checkpoint, load_cfg={"actor": True, "critic": False, "optimizer": False, "iteration": False})
    return env, runner, GroupPolicy([runner.get_inference_policy(device=str(env.device))], env.num_envs)


def load_actor(checkpoint: str | Path, obs_template, device: str) -> torch.nn.Module:
    """The actor of a checkpoint as an rsl-rl model in eval mode (no environment needed)."""
    from rsl_rl.utils import resolve_callable

    from hexnewton.rl.policies import rsl_rl_config

    data = read_checkpoint(checkpoint)
    cfg = from_yaml_text(data["infos"]["config_yaml"], str(checkpoint))
    spec = rsl_rl_config(cfg)
    actor_cfg = dict(spec["actor"])
    actor = resolve_callable(actor_cfg.pop("class_name"))(
        obs_template, spec["obs_groups"], "actor", len(JOINT_NAMES), **actor_cfg
    )
    actor.load_state_dict(data["actor_state_dict"])
    return actor.to(device).eval()


class GroupPolicy:
    """Several controllers acting on consecutive groups of one simulator's envs (``group_size`` envs each).

    Deterministic actions of neighbouring controllers of one architecture (no observation normalisation) come
    from one ``torch.func.vmap`` of their stacked MLPs, so the study's 60 controllers cost four forward passes per
    control step (each training terrain's centralized and decentralized ones), not 60; a stochastic call, or a
    controller that cannot be stacked, runs each actor on its own. A stackable controller without stackable
    neighbours goes through the vmap too (a stack of one): a plain forward pass rounds differently in the last bit
    (2.4e-7 in an action, the CPU), which a height field amplifies, while a controller's rows of the vmap came out
    bit-identical in stacks of 1, 2, 5 and 15 (the CPU) — so its episodes do not depend on who shares the simulator.
    """

    def __init__(self, actors: list[torch.nn.Module], group_size: int, noise_seed: int = EVAL_SEED):
        self.actors, self.group_size = actors, group_size
        self.noise_seed = noise_seed
        self.generator: torch.Generator | None = None  # the sampled calls' noise (made at the first)
        self.stds: dict[int, torch.Tensor] = {}  # per run of stacked controllers, their action stds stacked
        runs: list[list[int]] = []  # maximal runs of neighbouring actors that can be stacked
        for k, actor in enumerate(actors):
            if runs and _stackable(actors[runs[-1][-1]], actor):
                runs[-1].append(k)
            else:
                runs.append([k])
        # (first actor, end, stacked MLP parameters or None: each actor on its own)
        self.runs = [
            (
                run[0],
                run[-1] + 1,
                stacked_params([actors[k].mlp for k in run]) if _stackable(actors[run[0]], actors[run[0]]) else None,
            )
            for run in runs
        ]
        self.forwards = {lo: vmapped_forward(actors[lo].mlp) for lo, _, params in self.runs if params is not None}

    def __call__(self, obs, stochastic_output: bool = False):
        """Each controller's actions on its rows: the policy's mean, or with ``stochastic_output`` a draw from its
        Gaussian, mean + std * N(0, 1). The N(0, 1) is drawn once per call, from one generator seeded with
        ``noise_seed``, for every controller alike: the same noise for every controller, whoever shares the
        simulator (common random numbers), and the numbers a generator of each controller's own, seeded alike,
        would draw, in a few operations instead of a few per controller. The stds are read at the first sampled
        call (an evaluation does not change its controllers)."""
        parts, base_noise = [], None
        for lo, hi, params in self.runs:
            if params is None:
                parts.extend(
                    self.actors[k](
                        obs[k * self.group_size : (k + 1) * self.group_size], stochastic_output=stochastic_output
                    )
                    for k in range(lo, hi)
                )
                continue
            first, rows = self.actors[lo], slice(lo * self.group_size, hi * self.group_size)
            inputs = model_inputs(first, obs[rows]).view(hi - lo, self.group_size, -1)
            output = self.forwards[lo](params, inputs).flatten(0, 1)
            mean = first.distribution.deterministic_output(output) if first.distribution is not None else output
            if stochastic_output and first.distribution is not None:
                if base_noise is None:  # this call's one draw, for every controller
                    if self.generator is None:
                        self.generator = torch.Generator(device=obs.device).manual_seed(self.noise_seed)
                    shape = (self.group_size, len(JOINT_NAMES))
                    base_noise = torch.randn(shape, generator=self.generator, device=obs.device)
                if lo not in self.stds:
                    self.stds[lo] = torch.stack([action_std(self.actors[k]) for k in range(lo, hi)]).unsqueeze(1)
                mean = mean + (base_noise * self.stds[lo]).flatten(0, 1)  # std * N(0, 1), each controller's rows
            parts.append(mean)
        return torch.cat(parts)


def _stackable(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    """Whether the deterministic actions of ``a`` and ``b`` can come from one vmapped MLP."""
    return (
        type(a) is type(b)
        and not a.obs_normalization
        and not b.obs_normalization
        and list(a.obs_groups) == list(b.obs_groups)
        and [(n, p.shape) for n, p in a.mlp.named_parameters()] == [(n, p.shape) for n, p in b.mlp.named_parameters()]
    )


def evaluate_side_by_side(
    checkpoints: list[str | Path],
    terrain: str,
    episodes: int,
    device: str,
    joint_noise: float = EVAL_INIT_JOINT_NOISE,
    max_steps: int | None = None,
    stochastic: bool = False,
    overrides: dict | None = None,
    group_overrides: list[dict] | None = None,
) -> list[dict[str, np.ndarray]]:
    """``episodes`` episodes of each controller on ``terrain``, all in one simulator (one group of envs per
    controller, each group from the same EVAL_SEED starts): the study's evaluation. ``stochastic``: actions drawn from
    each policy's Gaussian (the original's evaluation), else its mean. ``overrides`` (dotted keys) change the
    evaluation config further (the ground of a study profile, say); ``group_overrides``, one per checkpoint (a
    checkpoint may come more than once), the perturbations of its group alone (``env.perturb.*`` keys: the levels of a
    robustness grid side by side). Per checkpoint its episodes' results, as :func:`run_episodes` gives them."""
    env, policy = side_by_side(checkpoints, terrain, episodes, device, joint_noise, overrides, group_overrides)
    results, _ = run_episodes(env, policy, max_steps=max_steps, stochastic=stochastic)
    return [
        {key: value[k * episodes : (k + 1) * episodes] for key, value in results.items()}
        for k in range(len(checkpoints))
    ]


def side_by_side(
    checkpoints: list[str | Path],
    terrain: str,
    episodes: int,
    device: str,
    joint_noise: float = EVAL_INIT_JOINT_NOISE,
    overrides: dict | None = None,
    group_overrides: list[dict] | None = None,
) -> tuple[HexapodEnv, GroupPolicy]:
    """The simulator and the controllers of :func:`evaluate_side_by_side` (its arguments), not yet run."""
    cfg = evaluation_config(checkpoints[0], terrain, episodes * len(checkpoints), device, joint_noise, overrides)
    # one per checkpoint's group: HexapodEnv refuses any other count
    group_perturb = [perturb_fields(o) for o in group_overrides] if group_overrides is not None else None
    env = HexapodEnv(
        cfg.env,
        cfg.num_envs,
        device=str(cfg.device),
        seed=[EVAL_SEED] * len(checkpoints),
        group_size=episodes,
        group_perturb=group_perturb,
    )
    template = env.get_observations()[:episodes]
    loaded: dict[str, torch.nn.Module] = {}  # a checkpoint that comes several times is loaded once
    for c in checkpoints:
        if str(c) not in loaded:
            loaded[str(c)] = load_actor(c, template, str(env.device))
    return env, GroupPolicy([loaded[str(c)] for c in checkpoints], episodes)


def perturb_fields(overrides: dict) -> dict:
    """``env.perturb.<field>`` keys -> ``<field>``; any other key is refused (only perturbations differ between the
    groups of one simulator)."""
    prefix = "env.perturb."
    other = sorted(k for k in overrides if not k.startswith(prefix))
    if other:
        raise ConfigError(f"the groups of one simulator differ only in env.perturb.* settings, got {other}")
    return {k[len(prefix) :]: v for k, v in overrides.items()}


@dataclass
class Rollout:
    """Per-step records of the envs (filled only when ``record=True``)."""

    time: list = field(default_factory=list)
    joint_positions: list = field(default_factory=list)
    joint_velocities: list = field(default_factory=list)
    body_poses: list = field(default_factory=list)
    foot_contacts: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    rewards: list = field(default_factory=list)
    dones: list = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: np.stack(values) for name, values in self.__dict__.items()}


def run_episodes(
    env: HexapodEnv,
    policy,
    *,
    stochastic: bool = False,
    record: bool = False,
    on_step=None,
    max_steps: int | None = None,
    progress_every: int = 256,
    check_every: int = 16,
) -> tuple[dict[str, np.ndarray], Rollout]:
    """Run every env until its first episode ends (or ``max_steps``); return per-env episode results.

    Results: ``return``, ``length`` (steps), ``distance`` [m] along +x, ``mean_velocity`` [m/s],
    ``end_reason`` (name), ``fell`` (1 if the body touched the ground or flipped, whether or not that ended it),
    ``flipped`` (1 if the body flipped, whether or not that ended it).
    Episodes still running at ``max_steps`` are reported as time-outs so far.

    Whether all episodes have ended is read to the host (a synchronisation) only every ``check_every`` steps
    without ``record``/``on_step``, so the GPU is not left idle while the host launches the next step; the steps
    run after the last episode ended change no result (an env's result is taken when its first episode ends).
    """
    obs = env.reset()
    n = env.num_envs
    finished = torch.zeros(n, dtype=torch.bool, device=env.device)
    results = torch.zeros(n, 5, device=env.device)
    running_return = torch.zeros(n, device=env.device)
    rollout = Rollout()
    steps = max_steps or env.max_episode_length
    started = time.perf_counter()
    with torch.inference_mode():
        for step in range(steps):
            actions = policy(obs, stochastic_output=True) if stochastic else policy(obs)
            if record:
                rollout.time.append(step * env.control_dt)
                rollout.joint_positions.append(env.joint_positions().cpu().numpy().copy())
                rollout.joint_velocities.append(env.joint_velocities().cpu().numpy().copy())
                rollout.body_poses.append(env.body_poses().cpu().numpy().copy())
                rollout.foot_contacts.append(env.foot_contact.numpy().copy())
            obs, rewards, dones, _ = env.step(actions)
            if record:
                rollout.actions.append(actions.cpu().numpy().copy())
                rollout.rewards.append(rewards.cpu().numpy().copy())
                rollout.dones.append(dones.cpu().numpy().copy())
            if on_step is not None:
                on_step(env)
            running_return += torch.where(finished, torch.zeros_like(rewards), rewards)
            newly = (dones > 0) & ~finished
            # torch.where, not results[newly] = ...: a boolean-mask write reads the mask's size to the host every step
            results = torch.where(newly.unsqueeze(-1), env.final_episode_buf, results)
            finished |= newly
            if (record or on_step is not None or (step + 1) % check_every == 0) and bool(finished.all()):
                break
            if progress_every and (step + 1) % progress_every == 0:
                elapsed = time.perf_counter() - started
                print(
                    f"  step {step + 1}/{steps}: {int(finished.sum())} of {n} episodes finished, {elapsed:.0f} s so "
                    "far, "
                    f"at most {elapsed / (step + 1) * (steps - step - 1):.0f} s left at this pace",
                    flush=True,
                )
    open_envs = ~finished
    if bool(open_envs.any()):
        # still walking when max_steps ran out: report what they have so far
        base_x = env.body_poses()[:, 0, 0]
        spawn_x = torch.as_tensor(env.spawn_x.numpy(), device=env.device)
        results = results.clone()  # made in inference mode above, written to here
        results[open_envs, 0] = running_return[open_envs]
        results[open_envs, 1] = env.episode_length_buf[open_envs].float()
        results[open_envs, 2] = (base_x - spawn_x)[open_envs]
        results[open_envs, 3] = 4.0
        results[open_envs, 4] = env.fell_buf[open_envs].float()
    env.warn_if_overflowed()
    r = results.cpu().numpy()
    length = r[:, 1]
    fall_bits = r[:, 4].astype(int)
    return {
        "return": r[:, 0],
        "length": length,
        "distance": r[:, 2],
        "mean_velocity": r[:, 2] / np.maximum(length, 1) / env.control_dt,
        "end_reason": np.array([END_REASONS.get(int(code), "unknown") for code in r[:, 3]]),
        "fell": (fall_bits != 0).astype(int),
        "flipped": ((fall_bits & FALL_FLIPPED) != 0).astype(int),
    }, rollout


def summarize(results: dict[str, np.ndarray]) -> dict:
    reasons = results["end_reason"]
    return {
        "episodes": int(len(reasons)),
        "mean_return": float(np.mean(results["return"])),
        "std_return": float(np.std(results["return"], ddof=1)) if len(reasons) > 1 else 0.0,
        "mean_forward_velocity": float(np.mean(results["mean_velocity"])),
        "mean_distance": float(np.mean(results["distance"])),
        "mean_length": float(np.mean(results["length"])),
        # a fall: the body touched the ground or flipped, whether or not that ended the episode, unless the episode
        # ended in a guarded reset (counted there); files written before the fall record: one that ended by either
        "falls": int(np.sum((results["fell"] != 0) & (reasons != "guarded_reset")))
        if "fell" in results
        else int(np.sum((reasons == "body_contact") | (reasons == "flip"))),
        # a flip, whether or not it ended the episode (None in files written before flips were recorded)
        "flips": int(np.sum((results["flipped"] != 0) & (reasons != "guarded_reset")))
        if "flipped" in results
        else None,
        "self_collisions": int(np.sum(reasons == "self_collision")),
        "time_outs": int(np.sum(reasons == "time_out")),
        "off_terrain": int(np.sum(reasons == "off_terrain")),
        "guarded_resets": int(np.sum(reasons == "guarded_reset")),
    }


EPISODE_COLUMNS = ("episode", "return", "length", "distance", "mean_velocity", "end_reason", "fell", "flipped")


def summarize_rows(rows: list[dict]) -> dict:
    """:func:`summarize` of an episode CSV's rows (as :func:`write_episode_csv` writes them)."""
    numeric = ("return", "length", "distance", "mean_velocity")
    numbers = {key: np.array([float(r[key]) for r in rows]) for key in numeric}
    for key in ("fell", "flipped"):  # absent from files written before they were recorded
        if rows and rows[0].get(key) not in (None, ""):
            numbers[key] = np.array([int(r[key]) for r in rows])
    return summarize({**numbers, "end_reason": np.array([r["end_reason"] for r in rows])})


def write_episode_csv(path: str | Path, results: dict[str, np.ndarray]) -> None:
    """Per-episode results (as :func:`run_episodes` returns them) to CSV, written atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = io.StringIO()
    writer = csv.writer(text)
    writer.writerow(EPISODE_COLUMNS)
    for i in range(len(results["return"])):
        writer.writerow(
            [
                i,
                f"{results['return'][i]:.6f}",
                int(results["length"][i]),
                f"{results['distance'][i]:.6f}",
                f"{results['mean_velocity'][i]:.6f}",
                results["end_reason"][i],
                int(results["fell"][i]) if "fell" in results else "",
                int(results["flipped"][i]) if "flipped" in results else "",
            ]
        )
    atomic_write_text(path, text.getvalue())
