"""One PPO update for many learners at once (``torch.func.vmap`` over stacked parameters).

With dozens of small learners on one simulator the PPO updates, not the physics, become the cost. Learners of
the same architecture, training mode and PPO settings differ only in their parameters and data, so their
updates can run as one batched computation: parameters and Adam moments are stacked along a learner axis, each
learner draws its own minibatch permutation, per-learner losses and gradients come from one vmapped
``torch.func.grad`` call, gradients are clipped per learner (per leg for ``ippo``) and one Adam step with a
per-learner learning rate updates everything. Afterwards the parameters and optimizer states are written back,
so every learner's rsl-rl objects (acting, checkpoints, logging) stay what they were.

The maths follows rsl-rl's ``PPO.update`` and :class:`hexnewton.ippo.IPPO`; ``tests/test_batched_update.py``
checks that a full-batch update matches them.
"""

from __future__ import annotations

import math

import torch
from torch.func import functional_call, grad, vmap

from hexnewton.errors import ConfigError
from hexnewton.ippo import IPPO
from hexnewton.policies import NUM_LEGS

LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def check_batchable(algs) -> None:
    """Raise ConfigError unless ``algs`` can be batched: one architecture, training mode and PPO setting."""
    first = algs[0]
    kinds = {(type(a), type(a.actor), type(a.critic)) for a in algs}
    if len(kinds) != 1:
        raise ConfigError("batched updates need learners of one architecture and training mode")
    for a in algs:
        if a.actor.obs_normalization or a.critic.obs_normalization:
            raise ConfigError("batched updates do not support policy.obs_normalization=true")
        if a.actor.distribution.std_type != "scalar":
            raise ConfigError("batched updates support the scalar Gaussian std only")
        if a.rnd is not None or a.symmetry is not None or a.is_multi_gpu:
            raise ConfigError("batched updates do not support RND, symmetry or multi-GPU learners")
        for key in ("num_learning_epochs", "num_mini_batches", "clip_param", "value_loss_coef", "entropy_coef",
                    "max_grad_norm", "use_clipped_value_loss", "schedule", "desired_kl", "normalize_advantage_per_mini_batch"):
            if getattr(a, key) != getattr(first, key):
                raise ConfigError(f"batched updates need one PPO setting '{key}' for all learners")


def gaussian_log_prob(actions: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """Element-wise log-density of ``actions`` under N(mean, std), as torch's ``Normal.log_prob``."""
    return -((actions - mean) ** 2) / (2 * std**2) - torch.log(std) - LOG_SQRT_2PI


def model_inputs(model, observations) -> torch.Tensor:
    """The input of ``model``'s MLP: its observation groups side by side (no normalisation: not batchable)."""
    return torch.cat([observations[g] for g in model.obs_groups], dim=-1)


def _stack(tensors: list[torch.Tensor]) -> torch.Tensor:
    return torch.stack([t.detach() for t in tensors])


def batched_update(algs: list) -> list[dict[str, float]]:
    """Run ``update()`` of every algorithm in ``algs`` (rsl-rl PPO or IPPO) as one batched computation."""
    check_batchable(algs)
    first = algs[0]
    ippo = isinstance(first, IPPO)
    K = len(algs)
    device = first.device

    # --- stacked parameters and Adam state --------------------------------------------------------------
    actor_names = [n for n, _ in first.actor.mlp.named_parameters()]
    critic_names = [n for n, _ in first.critic.mlp.named_parameters()]
    live = {
        **{f"actor.{n}": [dict(a.actor.mlp.named_parameters())[n] for a in algs] for n in actor_names},
        **{f"critic.{n}": [dict(a.critic.mlp.named_parameters())[n] for a in algs] for n in critic_names},
        "std": [a.actor.distribution.std_param for a in algs],
    }
    params = {key: _stack(plist) for key, plist in live.items()}
    betas, eps = first.optimizer.param_groups[0]["betas"], first.optimizer.param_groups[0]["eps"]
    moments = {}
    for key, plist in live.items():
        m1, m2, steps = [], [], []
        for alg, p in zip(algs, plist):
            state = alg.optimizer.state.get(p, {})
            m1.append(state.get("exp_avg", torch.zeros_like(p)))
            m2.append(state.get("exp_avg_sq", torch.zeros_like(p)))
            steps.append(float(state.get("step", torch.tensor(0.0))))
        moments[key] = [_stack(m1), _stack(m2), torch.tensor(steps, device=device)]
    lr = torch.tensor([a.learning_rate for a in algs], device=device)
    std_lo, std_hi = first.actor.distribution.std_range

    # --- stacked rollout data (K, T*N, ...) ---------------------------------------------------------------
    def flat(t: torch.Tensor) -> torch.Tensor:
        return t.flatten(0, 1)

    data = {
        "actor_obs": _stack([flat(model_inputs(a.actor, a.storage.observations)) for a in algs]),
        "critic_obs": _stack([flat(model_inputs(a.critic, a.storage.observations)) for a in algs]),
        "actions": _stack([flat(a.storage.actions) for a in algs]),
        "old_log_prob": _stack([flat(a.storage.actions_log_prob) for a in algs]),
        "advantages": _stack([flat(a.storage.advantages) for a in algs]),
        "returns": _stack([flat(a.storage.returns) for a in algs]),
        "old_values": _stack([flat(a.storage.values) for a in algs]),
        "old_mean": _stack([flat(a.storage.distribution_params[0]) for a in algs]),
        "old_std": _stack([flat(a.storage.distribution_params[1]) for a in algs]),
    }
    samples = data["actions"].shape[1]
    mini = samples // first.num_mini_batches
    clip, vcoef, ecoef = first.clip_param, first.value_loss_coef, first.entropy_coef
    actor_mlp, critic_mlp = first.actor.mlp, first.critic.mlp

    def loss_fn(p, batch):
        mean = functional_call(actor_mlp, {n: p[f"actor.{n}"] for n in actor_names}, (batch["actor_obs"],))
        values = functional_call(critic_mlp, {n: p[f"critic.{n}"] for n in critic_names}, (batch["critic_obs"],))
        std = p["std"].clamp(std_lo, std_hi)
        log_prob = gaussian_log_prob(batch["actions"], mean, std)
        entropy = (0.5 + LOG_SQRT_2PI + torch.log(std)).expand_as(mean)
        old_mean, old_std = batch["old_mean"], batch["old_std"]
        kl = torch.log(std / old_std) + (old_std**2 + (old_mean - mean) ** 2) / (2 * std**2) - 0.5
        if ippo:
            unit = lambda t: t.view(t.shape[0], NUM_LEGS, -1).sum(-1)  # noqa: E731
            log_prob, entropy, kl = unit(log_prob), unit(entropy), unit(kl)
            advantages, old_log_prob = batch["advantages"], batch["old_log_prob"]
        else:
            log_prob, entropy, kl = log_prob.sum(-1), entropy.sum(-1), kl.sum(-1)
            advantages, old_log_prob = batch["advantages"].squeeze(-1), batch["old_log_prob"].squeeze(-1)
        if first.normalize_advantage_per_mini_batch:
            advantages = (advantages - advantages.mean(0)) / (advantages.std(0) + 1e-8)
        ratio = torch.exp(log_prob - old_log_prob)
        surrogate = torch.max(-advantages * ratio, -advantages * ratio.clamp(1.0 - clip, 1.0 + clip)).mean(0).sum()
        if first.use_clipped_value_loss:
            clipped = batch["old_values"] + (values - batch["old_values"]).clamp(-clip, clip)
            value = torch.max((values - batch["returns"]).pow(2), (clipped - batch["returns"]).pow(2)).mean(0).sum()
        else:
            value = (batch["returns"] - values).pow(2).mean(0).sum()
        entropy_term = entropy.mean(0).sum()
        loss = surrogate + vcoef * value - ecoef * entropy_term
        kl_mean = kl.mean(0)
        return loss, (surrogate, value, entropy_term, kl_mean.max() if ippo else kl_mean)

    grads_of = vmap(grad(loss_fn, has_aux=True))
    learner = torch.arange(K, device=device)[:, None]
    units = NUM_LEGS if ippo else 1
    sums = torch.zeros(K, 3, device=device)
    updates = 0
    for _ in range(first.num_learning_epochs):
        order = torch.argsort(torch.rand(K, samples, device=device), dim=1)
        for i in range(first.num_mini_batches):
            idx = order[:, i * mini:(i + 1) * mini]
            batch = {key: value[learner, idx] for key, value in data.items()}
            grads, (surrogate, value, entropy, kl) = grads_of(params, batch)
            if first.desired_kl is not None and first.schedule == "adaptive":
                with torch.no_grad():
                    lr = torch.where(kl > first.desired_kl * 2.0, torch.clamp(lr / 1.5, min=1e-5), lr)
                    lr = torch.where((kl < first.desired_kl / 2.0) & (kl > 0.0), torch.clamp(lr * 1.5, max=1e-2), lr)
            _clip(grads, "actor.", units, first.max_grad_norm, K, extra=["std"])
            _clip(grads, "critic.", units, first.max_grad_norm, K)
            _adam(params, grads, moments, lr, betas, eps)
            sums += torch.stack([surrogate, value, entropy], 1).detach()
            updates += 1

    # --- write back -----------------------------------------------------------------------------------------
    with torch.no_grad():
        for key, plist in live.items():
            for k, (alg, p) in enumerate(zip(algs, plist)):
                p.copy_(params[key][k])
                state = alg.optimizer.state.setdefault(p, {})
                state["step"] = torch.tensor(float(moments[key][2][k]))
                state["exp_avg"] = moments[key][0][k].clone()
                state["exp_avg_sq"] = moments[key][1][k].clone()
    results = []
    host_lr, host_sums = lr.tolist(), (sums / max(updates, 1)).tolist()
    for k, alg in enumerate(algs):
        alg.learning_rate = host_lr[k]
        for group in alg.optimizer.param_groups:
            group["lr"] = alg.learning_rate
        alg.storage.clear()
        surrogate, value, entropy = host_sums[k]
        scale = NUM_LEGS if ippo else 1
        results.append({"value": value / scale, "surrogate": surrogate / scale, "entropy": entropy / scale})
    return results


def _clip(grads: dict, prefix: str, units: int, max_norm: float, K: int, extra: tuple | list = ()) -> None:
    """Clip gradient norms per learner and, for ``units`` > 1 (legs), per unit of each learner."""
    keys = [k for k in grads if k.startswith(prefix)] + list(extra)
    views = [grads[k].view(K, units, -1) for k in keys]
    norm = torch.sqrt(sum(v.pow(2).sum(-1) for v in views))  # (K, units)
    scale = (max_norm / (norm + 1e-6)).clamp(max=1.0)
    for v in views:
        v.mul_(scale.unsqueeze(-1))


def _adam(params: dict, grads: dict, moments: dict, lr: torch.Tensor, betas, eps: float) -> None:
    """Adam (as torch.optim.Adam, no weight decay) with a learning rate per learner (axis 0)."""
    b1, b2 = betas
    with torch.no_grad():
        for key, p in params.items():
            m1, m2, step = moments[key]
            g = grads[key]
            step += 1
            m1.mul_(b1).add_(g, alpha=1 - b1)
            m2.mul_(b2).addcmul_(g, g, value=1 - b2)
            shape = (-1,) + (1,) * (p.dim() - 1)
            bias1 = (1 - b1 ** step).view(shape)
            bias2 = (1 - b2 ** step).view(shape)
            denom = (m2 / bias2).sqrt_().add_(eps)
            p.sub_(lr.view(shape) / bias1 * m1 / denom)
