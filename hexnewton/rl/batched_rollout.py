"""Acting, recording and returns for many learners at once: one batched forward pass per group and control step.

With dozens of small learners on one simulator, calling every learner's ``act``/``process_env_step`` one after
another costs host time in every control step (on the H100, 0.345 s of the 2.21 s of one study iteration of
30 learners x 1024 envs). Learners of one architecture and training mode whose env groups are neighbours act as
one :class:`LearnerGroup`: their parameters are stacked (once per iteration, after the updates), one
batched forward pass of the actor and one of the critic give every learner's actions and values, and one write
per field records the step into their rollout storages, which are made views of one stacked tensor per field
(learner ``k``'s storage is ``stacked[k]``), so everything else rsl-rl does with a storage is unchanged.

The sampling noise of a group comes from one draw of torch's random stream, so a learner of a group sees other
(equally distributed) noise than it would alone; training them one after another (``batched_updates=false``)
keeps each learner bit-identical to training it alone. ``tests/test_batched_rollout.py`` checks that what a
group records is what each learner's own ``act``/``process_env_step``/``compute_returns`` would record for the
same actions.
"""

from __future__ import annotations

import functools

import torch
from tensordict import TensorDict
from torch import nn
from torch.func import functional_call, vmap

from hexnewton.errors import ConfigError
from hexnewton.rl.batched_update import check_batchable, gaussian_log_prob, model_inputs
from hexnewton.rl.ippo import IPPO, gae_returns
from hexnewton.rl.policies import NUM_LEGS, LegMLP


def vmapped_forward(module: torch.nn.Module):
    """``f(stacked_params, x)``: ``module`` applied with learner k's parameters to ``x[k]``."""
    return vmap(lambda params, x: functional_call(module, params, (x,)))


def stacked_forward(module: torch.nn.Module):
    """``f(stacked_params, x)`` as :func:`vmapped_forward` gives it, written out as batched matrix products over the
    learners for this project's two kinds of network (rsl-rl's MLP, the decentralized :class:`LegMLP`): the same
    function in fewer host operations per call than vmap's functional call, which swaps every parameter into the
    module and back (the rollout's acting is bound by the host's launches with many small learners). Any other module
    goes through :func:`vmapped_forward`."""
    if isinstance(module, LegMLP):
        return functools.partial(_leg_mlp_forward, module)
    if isinstance(module, nn.Sequential) and all(
        isinstance(layer, nn.Linear) or next(layer.parameters(), None) is None for layer in module
    ):
        return functools.partial(_mlp_forward, module)
    return vmapped_forward(module)


def _mlp_forward(module: nn.Sequential, params: dict[str, torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """rsl-rl's MLP with learner k's parameters (stacked along the first axis) applied to ``x[k]``: (K, N, in)."""
    for name, layer in module._modules.items():  # every layer: rsl-rl's MLP repeats one activation module
        if isinstance(layer, nn.Linear):
            x = torch.baddbmm(params[f"{name}.bias"].unsqueeze(1), x, params[f"{name}.weight"].transpose(1, 2))
        else:  # an activation or a reshape of the last axis: elementwise over the learners
            x = layer(x)
    return x


def _leg_mlp_forward(module: LegMLP, params: dict[str, torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """:class:`LegMLP` with learner k's parameters applied to ``x[k]``: (K, N, obs) -> (K, N, legs * outputs), every
    learner's legs in one batched product per layer."""
    K, N, legs = x.shape[0], x.shape[1], module.num_legs
    h = x[:, :, module.index] * module.input_mask  # (K, N, legs, width); padded slots zeroed
    h = h.permute(0, 2, 1, 3).reshape(K * legs, N, -1)
    names = [f"hidden.{i}" for i in range(len(module.hidden))] + ["output"]
    for name in names:
        weight = params[f"{name}.weight"]  # (K, legs, fan_in, fan_out)
        bias = params[f"{name}.bias"].reshape(K * legs, 1, -1)
        h = torch.baddbmm(bias, h, weight.reshape(K * legs, *weight.shape[2:]))
        if name != "output":
            h = module.activation(h)
    return h.view(K, legs, N, -1).transpose(1, 2).reshape(K, N, -1)  # leg-major, as LegMLP's output


def stacked_params(
    modules: list[torch.nn.Module], out: dict[str, torch.Tensor] | None = None
) -> dict[str, torch.Tensor]:
    """Every parameter of ``modules`` (one architecture) stacked along a new first axis, by parameter name; with
    ``out``, written into its tensors (which stay the same objects) and returned. Each module's parameters are
    listed once, not once per parameter name."""
    per_module = [dict(m.named_parameters()) for m in modules]
    if out is None:
        return {n: torch.stack([p[n].detach() for p in per_module]) for n in per_module[0]}
    for n, tensor in out.items():
        torch.stack([p[n].detach() for p in per_module], out=tensor)
    return out


class LearnerGroup:
    """K learners (rsl-rl PPO or :class:`~hexnewton.rl.ippo.IPPO` of one architecture) acting on K neighbouring
    env groups of ``num_envs`` envs each: rows ``[lo, lo + K * num_envs)`` of the simulator."""

    def __init__(self, algs: list, lo: int, num_envs: int):
        check_batchable(algs)
        first = algs[0]
        for alg in algs:
            if alg.gamma != first.gamma or alg.lam != first.lam:
                raise ConfigError("a learner group needs one discount (gamma) and one GAE lambda")
        self.algs, self.K, self.N = algs, len(algs), num_envs
        self.lo, self.hi = lo, lo + len(algs) * num_envs
        self.per_leg = isinstance(first, IPPO)
        self.actor_forward, self.critic_forward = stacked_forward(first.actor.mlp), stacked_forward(first.critic.mlp)
        self.std_range = first.actor.distribution.std_range
        self._stack_storage()

    def _stack_storage(self) -> None:
        """Make every learner's storage fields views ``stacked[k]`` of one (K, T, N, ...) tensor per field."""
        storages = [a.storage for a in self.algs]
        st = storages[0]
        T = st.num_transitions_per_env
        device = st.device
        obs = TensorDict(
            {key: torch.stack([s.observations[key] for s in storages]) for key in st.observations.keys()},
            batch_size=[self.K, T, self.N],
            device=device,
        )
        self.storage = {"observations": obs}
        for name in ("actions", "rewards", "dones", "values", "actions_log_prob", "returns", "advantages"):
            self.storage[name] = torch.stack([getattr(s, name) for s in storages])
        num_actions = st.actions.shape[-1]
        self.storage["mean"] = torch.zeros(self.K, T, self.N, num_actions, device=device)
        self.storage["std"] = torch.zeros(self.K, T, self.N, num_actions, device=device)
        for k, s in enumerate(storages):
            s.observations = obs[k]
            for name in ("actions", "rewards", "dones", "values", "actions_log_prob", "returns", "advantages"):
                setattr(s, name, self.storage[name][k])
            s.distribution_params = (self.storage["mean"][k], self.storage["std"][k])

    def refresh(self) -> None:
        """Stack the learners' current parameters (call after every update, before acting), into the same tensors
        every time (a captured rollout reads them where they are)."""
        actors, critics = [a.actor.mlp for a in self.algs], [a.critic.mlp for a in self.algs]
        stds = [a.actor.distribution.std_param.detach() for a in self.algs]
        if not hasattr(self, "std"):
            self.actor_params, self.critic_params = stacked_params(actors), stacked_params(critics)
            self.std = torch.stack(stds)
        else:
            stacked_params(actors, out=self.actor_params)
            stacked_params(critics, out=self.critic_params)
            torch.stack(stds, out=self.std)
        self.std.clamp_(self.std_range[0], self.std_range[1])  # (K, actions)

    def _inputs(self, model, obs: TensorDict) -> torch.Tensor:
        return model_inputs(model, obs).view(self.K, self.N, -1)

    def values(self, obs: TensorDict) -> torch.Tensor:
        """(K, N, values per learner) critic outputs for the group's rows ``obs`` of the simulator."""
        return self.critic_forward(self.critic_params, self._inputs(self.algs[0].critic, obs))

    def act(self, obs: TensorDict) -> torch.Tensor:
        """Sample every learner's actions for the group's rows ``obs`` (K * N rows) and record them."""
        step = self.algs[0].storage.step
        if step >= self.algs[0].storage.num_transitions_per_env:
            raise OverflowError("Rollout buffer overflow! Compute returns and update before acting again.")
        mean = self.actor_forward(self.actor_params, self._inputs(self.algs[0].actor, obs))  # (K, N, actions)
        std = self.std.unsqueeze(1).expand_as(mean)
        actions = mean + std * torch.randn_like(mean)
        log_prob = gaussian_log_prob(actions, mean, std)
        if self.per_leg:
            log_prob = log_prob.view(self.K, self.N, NUM_LEGS, -1).sum(-1)
        else:
            log_prob = log_prob.sum(-1, keepdim=True)
        self.last_values = self.values(obs)
        st = self.storage
        for key in st["observations"].keys():
            st["observations"][key][:, step].copy_(obs[key].view(self.K, self.N, -1))
        st["actions"][:, step].copy_(actions)
        st["values"][:, step].copy_(self.last_values)
        st["actions_log_prob"][:, step].copy_(log_prob)
        st["mean"][:, step].copy_(mean)
        st["std"][:, step].copy_(std)
        return actions.view(self.K * self.N, -1)

    def process_env_step(self, rewards: torch.Tensor, dones: torch.Tensor, time_outs: torch.Tensor) -> None:
        """Record the rewards (time-outs bootstrapped with the step's values, as rsl-rl does) and dones."""
        st, step = self.storage, self.algs[0].storage.step
        rewards = rewards.view(self.K, self.N, 1).expand_as(self.last_values)
        time_outs = time_outs.view(self.K, self.N, 1).to(rewards.dtype)
        st["rewards"][:, step].copy_(rewards + self.algs[0].gamma * (self.last_values * time_outs))
        st["dones"][:, step].copy_(dones.view(self.K, self.N, 1))
        for alg in self.algs:
            alg.storage.step += 1

    def rewind(self, step: int = 0) -> None:
        """Set every learner's rollout position to ``step`` (a captured rollout's Python side ran once, when it was
        recorded: the replay fills the records without counting them)."""
        for alg in self.algs:
            alg.storage.step = step

    def compute_returns(self, obs: TensorDict) -> None:
        """GAE returns and advantages of every learner (rsl-rl's ``compute_returns``, per leg for IPPO)."""
        first, st = self.algs[0], self.storage
        time_major = lambda t: t.transpose(0, 1)  # noqa: E731  (K, T, ...) -> (T, K, ...), a view
        gae_returns(
            time_major(st["rewards"]),
            time_major(st["values"]),
            time_major(st["dones"]),
            self.values(obs),
            first.gamma,
            first.lam,
            out=time_major(st["returns"]),
        )
        advantages = st["returns"] - st["values"]
        if not first.normalize_advantage_per_mini_batch:
            # per learner over all its samples and per value column: one column (rsl-rl), one per leg (IPPO)
            flat = advantages.view(self.K, -1, advantages.shape[-1])
            advantages = ((flat - flat.mean(1, keepdim=True)) / (flat.std(1, keepdim=True) + 1e-8)).view_as(advantages)
        st["advantages"].copy_(advantages)
        for k, alg in enumerate(self.algs):
            alg.storage.returns, alg.storage.advantages = st["returns"][k], st["advantages"][k]


def _kind(alg) -> tuple:
    return type(alg), type(alg.actor), type(alg.critic)


def learner_groups(algs: list, bounds: list[tuple[int, int]]) -> list[tuple[list[int], LearnerGroup | None]]:
    """Split learners into maximal runs of neighbours (learner k's env rows ``bounds[k]`` end where k + 1's begin)
    of one kind: ``[(members, group)]``, with group None for a learner that acts alone (a run of one, or of
    learners that cannot be batched, e.g. with observation normalisation)."""
    runs: list[list[int]] = []
    for k, alg in enumerate(algs):
        if runs and _kind(algs[runs[-1][-1]]) == _kind(alg) and bounds[runs[-1][-1]][1] == bounds[k][0]:
            runs[-1].append(k)
        else:
            runs.append([k])
    result = []
    for members in runs:
        group = None
        if len(members) > 1:
            lo, hi = bounds[members[0]]
            try:
                group = LearnerGroup([algs[k] for k in members], lo, hi - lo)
            except ConfigError:
                pass
        if group is None:
            result.extend(([k], None) for k in members)
        else:
            result.append((members, group))
    return result
