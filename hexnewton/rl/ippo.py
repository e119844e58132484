"""Independent PPO for the decentralized controller: six learners on one shared reward (the paper).

Each leg has its own value estimate (from its own observation, :class:`~hexnewton.rl.policies.LegMLPModel`
with one output per leg), its own advantages, its own probability ratio and clipping, and its own
gradient-norm clip. Adam is element-wise, so one optimizer over the stacked weights updates every leg
independently. The only coupling left is the adaptive learning rate, which follows the largest of the
six KL divergences (a fixed schedule removes it).
"""

from __future__ import annotations

import torch
from rsl_rl.algorithms import PPO
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

from hexnewton.errors import ConfigError
from hexnewton.rl.policies import NUM_LEGS, LegMLPModel


def gae_returns(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    last_values: torch.Tensor,
    gamma: float,
    lam: float,
    out: torch.Tensor,
) -> None:
    """Generalised advantage estimation (rsl-rl's recursion): ``out[t]`` = advantage + value of step ``t``.

    Time is the leading axis of ``rewards``, ``values``, ``dones`` (T, ...) and ``out``; ``last_values`` are the
    values after the last step. Trailing axes may be one value per env or one per leg.
    """
    advantage = 0
    steps = rewards.shape[0]
    for step in reversed(range(steps)):
        next_values = last_values if step == steps - 1 else values[step + 1]
        next_is_not_terminal = 1.0 - dones[step].float()
        delta = rewards[step] + next_is_not_terminal * gamma * next_values - values[step]
        advantage = delta + next_is_not_terminal * gamma * lam * advantage
        out[step] = advantage + values[step]


class PerLegRolloutStorage(RolloutStorage):
    """Rollout storage whose rewards, values, log-probs, returns and advantages have one column per leg."""

    def __init__(
        self, num_envs: int, num_transitions_per_env: int, obs: TensorDict, actions_shape, device: str, num_legs: int
    ):
        super().__init__("rl", num_envs, num_transitions_per_env, obs, actions_shape, device)
        shape = (num_transitions_per_env, num_envs, num_legs)
        self.rewards = torch.zeros(shape, device=device)
        self.values = torch.zeros(shape, device=device)
        self.actions_log_prob = torch.zeros(shape, device=device)
        self.returns = torch.zeros(shape, device=device)
        self.advantages = torch.zeros(shape, device=device)

    def add_transition(self, transition: RolloutStorage.Transition) -> None:
        if self.step >= self.num_transitions_per_env:
            raise OverflowError("Rollout buffer overflow! You should call clear() before adding new transitions.")
        self.observations[self.step].copy_(transition.observations)
        self.actions[self.step].copy_(transition.actions)
        self.rewards[self.step].copy_(transition.rewards)
        self.dones[self.step].copy_(transition.dones.view(-1, 1))
        self.values[self.step].copy_(transition.values)
        self.actions_log_prob[self.step].copy_(transition.actions_log_prob)
        if self.distribution_params is None:
            self.distribution_params = tuple(
                torch.zeros(self.num_transitions_per_env, *p.shape, device=self.device)
                for p in transition.distribution_params
            )
        for i, p in enumerate(transition.distribution_params):
            self.distribution_params[i][self.step].copy_(p)
        self.step += 1


class IPPO(PPO):
    """PPO with per-leg critics, advantages, ratios and clipping. Plugged in as ``hexnewton.rl.ippo:IPPO``."""

    actor: LegMLPModel
    critic: LegMLPModel

    def __init__(self, actor, critic, storage: RolloutStorage, **kwargs):
        if not isinstance(actor, LegMLPModel) or not isinstance(critic, LegMLPModel):
            raise ConfigError(
                "mode 'ippo' needs leg actors and per-leg critics (arch=decentralized); use mode=ctde otherwise"
            )
        if critic.mlp.outputs_per_leg != 1:
            raise ConfigError("mode 'ippo' needs a critic with one value per leg (outputs_per_leg=1)")
        super().__init__(actor, critic, storage, **kwargs)
        self.storage = PerLegRolloutStorage(
            storage.num_envs,
            storage.num_transitions_per_env,
            storage.observations[0],
            storage.actions_shape,
            storage.device,
            NUM_LEGS,
        )

    def act(self, obs: TensorDict) -> torch.Tensor:
        self.transition.hidden_states = (None, None)
        self.transition.actions = self.actor(obs, stochastic_output=True).detach()
        self.transition.values = self.critic(obs).detach()
        self.transition.actions_log_prob = self.actor.get_output_log_prob_per_leg(self.transition.actions).detach()
        self.transition.distribution_params = tuple(p.detach() for p in self.actor.output_distribution_params)
        self.transition.observations = obs
        return self.transition.actions

    def process_env_step(self, obs: TensorDict, rewards: torch.Tensor, dones: torch.Tensor, extras: dict) -> None:
        # every learner gets the shared reward; a time-out is bootstrapped with each leg's own value
        per_leg = rewards.view(-1, 1).expand(-1, NUM_LEGS).clone()
        if "time_outs" in extras:
            per_leg += self.gamma * self.transition.values * extras["time_outs"].view(-1, 1).to(self.device)
        self.transition.rewards = per_leg
        self.transition.dones = dones
        self.storage.add_transition(self.transition)
        self.transition.clear()

    def compute_returns(self, obs: TensorDict) -> None:
        st = self.storage
        gae_returns(st.rewards, st.values, st.dones, self.critic(obs).detach(), self.gamma, self.lam, out=st.returns)
        st.advantages = st.returns - st.values
        if not self.normalize_advantage_per_mini_batch:
            st.advantages = self._normalize_per_leg(st.advantages)

    @staticmethod
    def _normalize_per_leg(advantages: torch.Tensor) -> torch.Tensor:
        flat = advantages.reshape(-1, advantages.shape[-1])
        return (advantages - flat.mean(0)) / (flat.std(0) + 1e-8)

    def update(self) -> dict[str, float]:
        sums = {"value": 0.0, "surrogate": 0.0, "entropy": 0.0}  # device tensors: one host read per update
        updates = 0
        for batch in self.storage.mini_batch_generator(self.num_mini_batches, self.num_learning_epochs):
            advantages = batch.advantages
            if self.normalize_advantage_per_mini_batch:
                with torch.no_grad():
                    advantages = self._normalize_per_leg(advantages)
            self.actor(batch.observations, stochastic_output=True)
            log_prob = self.actor.get_output_log_prob_per_leg(batch.actions)  # (batch, legs)
            values = self.critic(batch.observations)  # (batch, legs)
            new_params = self.actor.output_distribution_params
            entropy = self.actor.output_entropy_per_leg

            if self.desired_kl is not None and self.schedule == "adaptive":
                with torch.inference_mode():
                    kl = self.actor.get_kl_divergence_per_leg(batch.old_distribution_params, new_params).mean(0).max()
                    if self.is_multi_gpu:
                        torch.distributed.all_reduce(kl, op=torch.distributed.ReduceOp.SUM)
                        kl /= self.gpu_world_size
                    if kl > self.desired_kl * 2.0:
                        self.learning_rate = max(1e-5, self.learning_rate / 1.5)
                    elif 0.0 < kl < self.desired_kl / 2.0:
                        self.learning_rate = min(1e-2, self.learning_rate * 1.5)
                    for group in self.optimizer.param_groups:
                        group["lr"] = self.learning_rate

            # per-leg clipped surrogate; each leg's loss is its own mean, summed so that every leg
            # receives exactly the gradient a lone PPO learner would
            ratio = torch.exp(log_prob - batch.old_actions_log_prob)
            surrogate = torch.max(
                -advantages * ratio, -advantages * ratio.clamp(1.0 - self.clip_param, 1.0 + self.clip_param)
            )
            surrogate_loss = surrogate.mean(0).sum()
            if self.use_clipped_value_loss:
                clipped = batch.values + (values - batch.values).clamp(-self.clip_param, self.clip_param)
                value_loss = torch.max((values - batch.returns).pow(2), (clipped - batch.returns).pow(2)).mean(0).sum()
            else:
                value_loss = (batch.returns - values).pow(2).mean(0).sum()
            loss = surrogate_loss + self.value_loss_coef * value_loss - self.entropy_coef * entropy.mean(0).sum()

            self.optimizer.zero_grad()
            loss.backward()
            if self.is_multi_gpu:
                self.reduce_parameters()
            self.actor.clip_grad_norm_per_leg(self.max_grad_norm)
            self.critic.clip_grad_norm_per_leg(self.max_grad_norm)
            self.optimizer.step()

            sums["value"] += value_loss.detach() / NUM_LEGS
            sums["surrogate"] += surrogate_loss.detach() / NUM_LEGS
            sums["entropy"] += entropy.mean().detach()
            updates += 1

        obs = self.storage.observations.flatten(0, 1)
        self.actor.update_normalization(obs)
        self.critic.update_normalization(obs)
        self.storage.clear()
        return {key: float(value) / max(updates, 1) for key, value in sums.items()}
