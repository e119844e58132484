"""SHAC, short-horizon actor-critic (Xu et al., "Accelerated Policy Learning with Parallel Differentiable
Simulation", ICLR 2022): a third trainer beside PPO and IPPO, ``scripts/train.py algorithm=shac``.

Each iteration runs ``shac.horizon`` control steps of every env on the differentiable robot
(:class:`hexnewton.sim.differentiable.DifferentiableHexapod`, Featherstone with soft contact on a plane) and takes
the gradient of

    loss = -1 / (envs x horizon) x sum over envs of [ sum_t gamma^t r_t + gamma^T V'(s_T) ]

with respect to the actor's parameters through the physics (actions drawn by reparameterisation, mean + std x noise,
so the action noise's scale is learned too); ``V'`` is a target critic, ``T`` the horizon's end or a time-out
(an env that falls or whose state turns non-finite gets no value beyond). The critic then fits TD(lambda) targets
of the horizon's rewards (detached) in ``critic_iterations`` passes of ``critic_mini_batches`` minibatches, and
the target critic follows it (``target_critic_alpha``). Envs run on across iterations; one whose episode ends is
reset standing, as HexapodEnv resets (``env.init_joint_noise`` applied), and its discount starts again.

The reward is the task's (``env.rewards``; the paper's: the body's forward velocity [m/s] at the step's end), by
HexapodEnv's own reward terms (:meth:`DifferentiableHexapod.reward`). Episodes end at
``env.episode_length`` steps (bootstrapped), a flip beyond ``env.max_tilt``, the base below ``shac.fall_height``, or
a non-finite state (not bootstrapped); the MuJoCo Warp environment's self-collision and body-contact terminations
have no counterpart here (the differentiable robot's shapes collide with the ground only).

Both architectures use the same actors as PPO (the centralized MLP; the decentralized controller's six
neighbour-masked leg networks), so a SHAC checkpoint plays, evaluates and exports like any other. The critic is one
MLP for both, on the actor's observation and the base's twist (SHAC's value only shapes the actor's gradient
through the bootstrap term; each leg network's gradient comes through the physics).

Bad input: gradients that come out non-finite are not applied: an env's non-finite rows are zeroed in the backward
pass (counted and named in the log), and an update whose gradients are still non-finite is skipped. A horizon whose
autograd graph would not fit in memory is refused before training starts, with the estimate.
"""

from __future__ import annotations

import copy
import csv
import datetime
import math
import os
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from rsl_rl.modules import MLP
from rsl_rl.utils import resolve_callable
from tensordict import TensorDict

from hexnewton.config import PerturbCfg, to_yaml
from hexnewton.errors import ConfigError, TrainingDiverged
from hexnewton.rl.checkpoints import CHECKPOINT_FORMAT, atomic_torch_save, non_finite_parameters, read_checkpoint
from hexnewton.rl.policies import rsl_rl_config
from hexnewton.rl.training import PROGRESS_EPISODE_COLUMNS, checkpoint_identity, describe
from hexnewton.robot import JOINT_NAMES
from hexnewton.sim.differentiable import DifferentiableCfg, DifferentiableHexapod, base_progress
from hexnewton.sim.geometry import rotate_vectors

PROGRESS_COLUMNS = (
    *PROGRESS_EPISODE_COLUMNS,
    "mean_step_reward",
    "steps_per_s",
    "collect_s",
    "update_s",
    "loss_actor",
    "loss_critic",
    "grad_norm",
    "nonfinite_envs",
    "skipped_updates",
    "action_std",
)
"""progress.csv's columns of a SHAC run: PPO's where they mean the same (collect_s: the rollout through the
physics; update_s: its backward pass and the critic's fit), then SHAC's own."""


def check_supported(cfg: DictConfig) -> None:
    """Refuse, in one line each, what the differentiable robot or this trainer does not do."""
    problems = []
    if cfg.env.terrain.name != "flat":
        problems.append(f"env.terrain.name={cfg.env.terrain.name} (the differentiable robot walks on a plane: flat)")
    if cfg.env.reset_mode != "stand":
        problems.append(f"env.reset_mode={cfg.env.reset_mode} (its episodes start standing: stand)")
    if cfg.env.action_mode != "torque":
        problems.append(f"env.action_mode={cfg.env.action_mode} (it takes torques: torque)")
    if cfg.policy.obs_normalization:
        problems.append("policy.obs_normalization=true (SHAC's actor sees the raw observation: false)")
    if OmegaConf.to_container(cfg.env.perturb) != OmegaConf.to_container(OmegaConf.structured(PerturbCfg)):
        problems.append("env.perturb.* (the differentiable robot has no perturbations: their defaults)")
    if cfg.arch == "decentralized" and cfg.mode != "ippo":
        problems.append(f"mode={cfg.mode} (SHAC has one critic for every architecture: ippo, the default)")
    if problems:
        raise ConfigError(f"algorithm=shac does not support {'; '.join(problems)}")


def available_memory(device: str) -> int:
    """[bytes] free memory of ``device``: the GPU's, or the host's available memory (Linux /proc/meminfo)."""
    if device.startswith("cuda"):
        return int(torch.cuda.mem_get_info(torch.device(device))[0])
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def saved_bytes(fn, exclude: tuple[torch.nn.Module, ...] = ()) -> tuple[object, int]:
    """``fn()``'s result and the bytes of the tensors its autograd graph keeps for the backward pass, each storage
    counted once; those of ``exclude``'s parameters and buffers left out (they are kept once, not per step)."""
    shared = {t.untyped_storage().data_ptr() for m in exclude for t in [*m.parameters(), *m.buffers()]}
    seen: dict[int, int] = {}

    def pack(t: torch.Tensor):
        storage = t.untyped_storage()
        if storage.data_ptr() not in shared:
            seen[storage.data_ptr()] = storage.nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        out = fn()
    return out, sum(seen.values())


def tilt(quat: torch.Tensor) -> torch.Tensor:
    """[rad] angle between the base's z axis and the world's, for quaternions (x, y, z, w)."""
    up = rotate_vectors(quat, (0.0, 0.0, 1.0))
    return torch.acos(up[:, 2].clamp(-1.0, 1.0))


class SHACTrainer:
    """SHAC on ``cfg.num_envs`` differentiable robots; the runner interface train.py drives (``learn``, ``save``,
    ``load``, ``current_learning_iteration``, ``total_env_steps``)."""

    def __init__(self, cfg: DictConfig, log_dir: str | Path | None) -> None:
        check_supported(cfg)
        self.run_cfg, self.cfg = cfg, cfg.shac
        self.device = str(cfg.device)
        self.num_envs = n = int(cfg.num_envs)
        self.sim = DifferentiableHexapod(
            cfg.env,
            n,
            self.device,
            DifferentiableCfg(substep=float(cfg.shac.substep), keep_substep_states=bool(cfg.shac.keep_substep_states)),
        )
        self.control_dt = self.sim.control_dt
        obs_dim = self.sim.layout.dim
        template = TensorDict({"policy": torch.zeros(n, obs_dim, device=self.device)}, batch_size=[n])
        spec = rsl_rl_config(cfg)  # the actor PPO trains, so a SHAC checkpoint loads like a PPO one
        actor_cfg = dict(spec["actor"])
        actor_cls = resolve_callable(actor_cfg.pop("class_name"))
        self.actor = actor_cls(template, spec["obs_groups"], "actor", len(JOINT_NAMES), **actor_cfg).to(self.device)
        self.critic = MLP(obs_dim + 6, 1, list(cfg.policy.hidden_dims), cfg.policy.activation).to(self.device)
        self.target_critic = copy.deepcopy(self.critic)
        for p in self.target_critic.parameters():
            p.requires_grad_(False)
        betas = tuple(float(b) for b in self.cfg.adam_betas)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=self.cfg.actor_learning_rate, betas=betas)
        self.critic_optimizer = torch.optim.Adam(
            self.critic.parameters(), lr=self.cfg.critic_learning_rate, betas=betas
        )
        self.noise = torch.Generator(device=self.device).manual_seed(int(cfg.seed))
        self.current_learning_iteration = 0
        self.total_env_steps = 0
        self.skipped_updates = 0
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.writer = None
        self.total_iterations = None  # set by learn(): the linear schedule's end
        self.joint_q, self.joint_qd = self._reset_states(n)
        self.body_q = self.sim.body_poses(self.joint_q)
        self.last_action = torch.zeros(n, len(JOINT_NAMES), device=self.device)
        self.episode_step = torch.zeros(n, dtype=torch.long, device=self.device)
        self.episode_return = torch.zeros(n, device=self.device)
        self.episode_distance = torch.zeros(n, device=self.device)

    # --- state ------------------------------------------------------------------------------------------------
    def _reset_states(self, count: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``count`` standing starts: the default pose with every joint moved by up to env.init_joint_noise [rad]."""
        q, qd = self.sim.initial_state()
        q, qd = q[:1].repeat(count, 1), qd[:1].repeat(count, 1)
        noise = float(self.run_cfg.env.init_joint_noise)
        if noise > 0:
            joints = torch.as_tensor(self.sim.joint_coords, device=q.device)
            u = torch.rand(count, len(joints), generator=self.noise, device=q.device)
            q[:, joints] += (2 * u - 1) * noise
        return q, qd

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Actions drawn from the actor's Gaussian by reparameterisation (differentiable in its mean and std)."""
        mean = self.actor(TensorDict({"policy": obs}, batch_size=[obs.shape[0]]))
        self.actor.distribution.update(mean)
        std = self.actor.distribution.std
        eps = torch.randn(mean.shape, generator=self.noise, device=mean.device)
        return mean + std * eps

    def critic_input(self, obs: torch.Tensor, joint_qd: torch.Tensor) -> torch.Tensor:
        return torch.cat([obs, joint_qd[:, :6]], dim=1)

    # --- one iteration ----------------------------------------------------------------------------------------
    def rollout(self, horizon: int) -> tuple[torch.Tensor, dict]:
        """``horizon`` control steps from the envs' states: the actor's loss (differentiable in its parameters) and
        the detached samples for the critic and the log."""
        c, n = self.cfg, self.num_envs
        gamma = float(c.gamma)
        q, qd, body_q, last = self.joint_q, self.joint_qd, self.body_q, self.last_action
        discount = torch.ones(n, device=self.device)
        loss = torch.zeros(n, device=self.device)
        inputs, rewards, next_values, dones, terminals = [], [], [], [], []
        finished = {"returns": [], "lengths": [], "distances": []}
        obs = self.sim.observe(body_q, last)
        for t in range(horizon):
            actions = self.act(obs)
            q_next, qd_next, body_next, twist_next = self.sim.step(q, qd, actions)
            progress = base_progress(q, q_next)
            finite = torch.isfinite(q_next).all(dim=1) & torch.isfinite(qd_next).all(dim=1)
            step_reward = self.sim.reward(torch.nan_to_num(body_next), torch.nan_to_num(twist_next), actions, last)
            reward = torch.where(finite, step_reward, torch.zeros_like(step_reward))
            obs_next = self.sim.observe(torch.nan_to_num(body_next), actions)
            self.episode_step += 1
            pose = torch.nan_to_num(q_next[:, :7], nan=0.0, posinf=0.0, neginf=0.0)
            terminal = ~finite | (pose[:, 2] < c.fall_height) | (tilt(pose[:, 3:7]) > self.run_cfg.env.max_tilt)
            done = terminal | (self.episode_step >= self.run_cfg.env.episode_length)
            value_next = self.target_critic(self.critic_input(obs_next, torch.nan_to_num(qd_next))).squeeze(-1)
            value_next = torch.where(terminal, torch.zeros_like(value_next), value_next)
            loss = loss - discount * reward
            ends_here = done | (t == horizon - 1)
            loss = loss - torch.where(ends_here, discount * gamma * value_next, torch.zeros_like(value_next))
            inputs.append(self.critic_input(obs, qd).detach())
            rewards.append(reward.detach())
            next_values.append(value_next.detach())
            dones.append(done)
            terminals.append(terminal)
            self.episode_return += reward.detach()
            self.episode_distance += torch.where(finite, progress.detach(), torch.zeros_like(progress))
            discount = torch.where(done, torch.ones_like(discount), discount * gamma)
            q, qd, body_q, last, obs = q_next, qd_next, body_next, actions, obs_next
            if bool(done.any()):
                idx = torch.nonzero(done).flatten()
                finished["returns"] += self.episode_return[idx].tolist()
                finished["lengths"] += self.episode_step[idx].tolist()
                finished["distances"] += self.episode_distance[idx].tolist()
                self.episode_return[idx] = 0.0
                self.episode_step[idx] = 0
                self.episode_distance[idx] = 0.0
                q, qd, body_q, last, obs = self._reset_done(done, q, qd, body_q, last, obs)
        self.joint_q, self.joint_qd, self.body_q, self.last_action = (
            q.detach(),
            qd.detach(),
            body_q.detach(),
            last.detach(),
        )
        samples = {
            "inputs": torch.stack(inputs),
            "rewards": torch.stack(rewards),
            "next_values": torch.stack(next_values),
            "dones": torch.stack(dones),
            "terminals": torch.stack(terminals),
            **finished,
        }
        return loss.sum() / (n * horizon), samples

    def _reset_done(self, done, q, qd, body_q, last, obs):
        """The envs of ``done`` put back standing (detached: no gradient crosses a reset); the others unchanged."""
        start_q, start_qd = self._reset_states(self.num_envs)
        start_body = self.sim.body_poses(start_q)
        start_last = torch.zeros_like(last)
        start_obs = self.sim.observation_forward(start_body, start_last)
        d1, d2 = done.view(-1, 1), done.view(-1, 1, 1)
        return (
            torch.where(d1, start_q, q),
            torch.where(d1, start_qd, qd),
            torch.where(d2, start_body, body_q),
            torch.where(d1, start_last, last),
            torch.where(d1, start_obs, obs),
        )

    def critic_targets(self, samples: dict) -> torch.Tensor:
        """TD(lambda) returns of the horizon's steps (horizon x envs), cut at each episode's end and at the horizon's
        last step (bootstrapped there by the target critic, or 0 beyond a fall)."""
        gamma, lam = float(self.cfg.gamma), float(self.cfg.lam)
        r, v, done = samples["rewards"], samples["next_values"], samples["dones"]
        targets = torch.zeros_like(r)
        later = v[-1]
        for t in reversed(range(r.shape[0])):
            cut = done[t] | (t == r.shape[0] - 1)
            blended = torch.where(cut, v[t], (1 - lam) * v[t] + lam * later)
            targets[t] = r[t] + gamma * blended
            later = targets[t]
        return targets

    def fit_critic(self, samples: dict) -> float:
        """The critic fitted to the TD(lambda) targets; the target critic moved towards it. Mean squared error of
        the last pass."""
        c = self.cfg
        x = samples["inputs"].flatten(0, 1)
        y = self.critic_targets(samples).flatten()
        batches = max(1, min(int(c.critic_mini_batches), len(x)))
        last = 0.0
        for _ in range(int(c.critic_iterations)):
            order = torch.randperm(len(x), generator=self.noise, device=x.device)
            total = 0.0
            for part in order.chunk(batches):
                err = self.critic(x[part]).squeeze(-1) - y[part]
                loss = (err * err).mean()
                self.critic_optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.critic.parameters(), c.max_grad_norm)
                self.critic_optimizer.step()
                total += float(loss.detach())
            last = total / batches
        alpha = float(c.target_critic_alpha)
        with torch.no_grad():
            for target, p in zip(self.target_critic.parameters(), self.critic.parameters()):
                target.mul_(alpha).add_(p, alpha=1 - alpha)
        return last

    def update_actor(self, loss: torch.Tensor) -> tuple[float, list[int], bool]:
        """The actor's step from ``loss``: its gradient norm, the envs whose gradients were non-finite (not applied),
        and whether the step was taken (not when the gradients are non-finite after all)."""
        self.actor_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        bad_envs = self.sim.take_nonfinite_envs()
        params = [p for p in self.actor.parameters() if p.grad is not None]
        norm = torch.nn.utils.clip_grad_norm_(params, self.cfg.max_grad_norm)
        if not bool(torch.isfinite(norm)) or not bool(torch.isfinite(loss.detach())):
            self.actor_optimizer.zero_grad(set_to_none=True)
            return float("nan"), bad_envs, False
        self.actor_optimizer.step()
        return float(norm), bad_envs, True

    def _set_learning_rates(self) -> None:
        if self.cfg.schedule != "linear" or not self.total_iterations:
            return
        left = max(0.0, 1.0 - self.current_learning_iteration / self.total_iterations)
        for group in self.actor_optimizer.param_groups:
            group["lr"] = self.cfg.actor_learning_rate * left
        for group in self.critic_optimizer.param_groups:
            group["lr"] = self.cfg.critic_learning_rate * left

    # --- memory -----------------------------------------------------------------------------------------------
    def check_memory(self) -> int:
        """Measure the autograd graph of one control step (bytes per env) and refuse a horizon whose graph would take
        more than ``shac.memory_fraction`` of the device's free memory. Returns the bytes per env and step."""

        def one_step():
            obs = self.sim.observe(self.body_q, self.last_action)
            actions = self.act(obs)
            q, qd, body, twist = self.sim.step(self.joint_q, self.joint_qd, actions)
            reward = self.sim.reward(body, twist, actions, self.last_action)
            return reward.sum() + self.target_critic(self.critic_input(obs, qd)).sum()

        rng = self.noise.get_state()  # the probe leaves the run's action noise as it found it
        _, graph = saved_bytes(one_step, exclude=(self.actor, self.critic, self.target_critic))
        self.noise.set_state(rng)
        per_env_step = math.ceil(graph / self.num_envs)
        need = per_env_step * self.num_envs * int(self.cfg.horizon)
        free = available_memory(self.device)
        if need > self.cfg.memory_fraction * free:
            raise ConfigError(
                f"shac.horizon={self.cfg.horizon} with {self.num_envs} envs needs about {need / 2**30:.2f} GiB of "
                f"autograd graph ({per_env_step / 1024:.1f} KiB per env and control step, measured), more than "
                f"{self.cfg.memory_fraction:g} of the {free / 2**30:.2f} GiB free on {self.device}: lower shac.horizon "
                f"or num_envs"
            )
        return per_env_step

    # --- the runner interface ---------------------------------------------------------------------------------
    def learn(self, iterations: int) -> None:
        """``iterations`` more iterations, logging each and saving every ``save_interval`` and at the end."""
        self.total_iterations = self.current_learning_iteration + iterations
        horizon = int(self.cfg.horizon)
        per_env_step = self.check_memory()
        print(
            f"shac: autograd graph {per_env_step / 1024:.1f} KiB per env and control step (measured), "
            f"{per_env_step * self.num_envs * horizon / 2**20:.0f} MiB per iteration",
            flush=True,
        )
        self._open_logs()
        started = time.perf_counter()
        for done_its in range(1, iterations + 1):
            self._set_learning_rates()
            t0 = time.perf_counter()
            loss, samples = self.rollout(horizon)
            t1 = time.perf_counter()
            norm, bad_envs, applied = self.update_actor(loss)
            critic_loss = self.fit_critic(samples)
            t2 = time.perf_counter()
            self.current_learning_iteration += 1
            self.total_env_steps += self.num_envs * horizon
            if not applied:
                self.skipped_updates += 1
            record = self._record(samples, loss, norm, bad_envs, critic_loss, t1 - t0, t2 - t1)
            self._log(record, applied, bad_envs, time.perf_counter() - started, done_its, iterations)
            it = self.current_learning_iteration
            if self.log_dir is not None and (it % self.run_cfg.save_interval == 0 or done_its == iterations):
                self.save(self.log_dir / f"model_{it}.pt")
        if self.writer is not None:
            self.writer.flush()

    def _record(self, samples, loss, norm, bad_envs, critic_loss, collect_s, update_s) -> dict:
        record = {
            "iteration": self.current_learning_iteration,
            "env_steps": self.total_env_steps,
            "episodes": len(samples["returns"]),
            "mean_step_reward": float(samples["rewards"].mean()),
            "steps_per_s": self.num_envs * samples["rewards"].shape[0] / max(collect_s + update_s, 1e-9),
            "collect_s": collect_s,
            "update_s": update_s,
            "loss_actor": float(loss.detach()),
            "loss_critic": critic_loss,
            "grad_norm": norm,
            "nonfinite_envs": len(bad_envs),
            "skipped_updates": self.skipped_updates,
            "action_std": float(self.actor.distribution.std.detach().mean()),
        }
        if samples["returns"]:
            lengths = torch.tensor(samples["lengths"], dtype=torch.float64)
            record["mean_return"] = sum(samples["returns"]) / len(samples["returns"])
            record["mean_episode_length"] = float(lengths.mean())
            record["mean_forward_velocity"] = sum(samples["distances"]) / float(lengths.sum()) / self.control_dt
        return record

    def _open_logs(self) -> None:
        if self.log_dir is None or self.writer is not None:
            return
        from torch.utils.tensorboard import SummaryWriter

        self.log_dir.mkdir(parents=True, exist_ok=True)
        purge = self.current_learning_iteration + 1 if self.current_learning_iteration > 0 else None
        self.writer = SummaryWriter(log_dir=str(self.log_dir), flush_secs=10, purge_step=purge)

    def _log(self, record: dict, applied: bool, bad_envs: list[int], elapsed: float, done_its: int, its: int) -> None:
        it = record["iteration"]
        if bad_envs or not applied:
            named = ", ".join(str(e) for e in bad_envs[:20]) + (", ..." if len(bad_envs) > 20 else "")
            what = "update skipped (non-finite gradients)" if not applied else "their gradients were not applied"
            envs = f"envs {named} gave non-finite gradients; " if bad_envs else ""
            print(f"iteration {it}: {envs}{what}", flush=True)
        if self.writer is not None:
            tags = {
                "mean_return": "Train/mean_reward",
                "mean_episode_length": "Train/mean_episode_length",
                "mean_forward_velocity": "Metrics/forward_velocity_mps",
                "mean_step_reward": "Train/mean_step_reward",
                "steps_per_s": "Perf/env_steps_per_s",
                "env_steps": "Perf/total_env_steps",
                "collect_s": "Perf/collection_time_s",
                "update_s": "Perf/learning_time_s",
                "loss_actor": "Loss/actor",
                "loss_critic": "Loss/critic",
                "grad_norm": "Loss/actor_grad_norm",
                "nonfinite_envs": "Loss/nonfinite_gradient_envs",
                "skipped_updates": "Loss/skipped_updates",
                "action_std": "Policy/mean_std",
            }
            for key, tag in tags.items():
                if key in record and math.isfinite(record[key]):
                    self.writer.add_scalar(tag, record[key], it)
            path = self.log_dir / "progress.csv"
            new = not path.exists()
            with open(path, "a", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=PROGRESS_COLUMNS, extrasaction="ignore")
                if new:
                    writer.writeheader()
                writer.writerow({k: record.get(k, "") for k in PROGRESS_COLUMNS})
        eta = datetime.timedelta(seconds=int(elapsed / done_its * (its - done_its)))
        ret = f"{record['mean_return']:8.2f}" if "mean_return" in record else "     n/a"
        print(
            f"it {it:5d}/{self.total_iterations} | steps {self.total_env_steps:>11,} | return {ret} | "
            f"reward/step {record['mean_step_reward']:+.3f} | {record['steps_per_s']:>7,.0f} steps/s | "
            f"rollout {record['collect_s']:5.2f}s backward+critic {record['update_s']:5.2f}s | ETA {eta}",
            flush=True,
        )

    def save(self, path: str | Path) -> None:
        data = {
            "actor_state_dict": self.actor.state_dict(),
            "critic_state_dict": self.critic.state_dict(),
            "target_critic_state_dict": self.target_critic.state_dict(),
            "actor_optimizer_state_dict": self.actor_optimizer.state_dict(),
            "critic_optimizer_state_dict": self.critic_optimizer.state_dict(),
        }
        bad = non_finite_parameters(data)
        if bad:
            raise TrainingDiverged(
                f"the SHAC run has non-finite parameters ({', '.join(bad[:3])}) at iteration "
                f"{self.current_learning_iteration}; {path} was not written"
            )
        data["iter"] = self.current_learning_iteration
        data["infos"] = {
            "format": CHECKPOINT_FORMAT,
            **checkpoint_identity(self.run_cfg),
            "algorithm": "shac",
            "task": self.run_cfg.task,
            "env_steps": self.total_env_steps,
            "skipped_updates": self.skipped_updates,
            "config_yaml": to_yaml(self.run_cfg),
        }
        atomic_torch_save(data, Path(path))

    def load(self, path: str | Path) -> None:
        """Continue from a SHAC checkpoint: networks, optimizers, iteration and env steps (the envs start anew)."""
        data = read_checkpoint(path)
        infos = data["infos"]
        if infos.get("algorithm") != "shac" or "target_critic_state_dict" not in data:
            raise ConfigError(f"checkpoint '{path}' is not a SHAC run's (algorithm={infos.get('algorithm', 'ppo')})")
        mine = checkpoint_identity(self.run_cfg)
        theirs = {key: infos.get(key) for key in mine}
        if theirs != mine:
            raise ConfigError(
                f"checkpoint '{path}' holds a {describe(theirs)} controller, but this run builds a {describe(mine)} one"
            )
        self.actor.load_state_dict(data["actor_state_dict"])
        self.critic.load_state_dict(data["critic_state_dict"])
        self.target_critic.load_state_dict(data["target_critic_state_dict"])
        self.actor_optimizer.load_state_dict(data["actor_optimizer_state_dict"])
        self.critic_optimizer.load_state_dict(data["critic_optimizer_state_dict"])
        self.current_learning_iteration = int(data["iter"])
        self.total_env_steps = int(infos.get("env_steps", 0))
        self.skipped_updates = int(infos.get("skipped_updates", 0))
