"""Policies: the centralized MLP and six neighbour-masked leg MLPs, as rsl-rl models.

The centralized controller is rsl-rl's own :class:`~rsl_rl.models.MLPModel` (84 -> 64 -> 64 -> 18, tanh).
The decentralized controller is :class:`LegMLPModel`: an ``MLPModel`` whose ``mlp`` is a
:class:`LegMLP`, six small networks with stacked weights evaluated in one batched pass. Each leg reads
only the observation indices that its neighbourhood (a graph from :mod:`hexnewton.layout`) gives it.
Because only ``mlp`` differs, rsl-rl's distribution, normalisation and ``as_jit()``/``as_onnx()`` export
work unchanged.
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn as nn
from omegaconf import DictConfig, OmegaConf
from rsl_rl.models import MLPModel
from rsl_rl.modules import EmpiricalNormalization, GaussianDistribution
from rsl_rl.utils import resolve_callable, resolve_nn_activation
from tensordict import TensorDict

from hexnewton.config import LEG_MATMULS, UPDATE_KEYS
from hexnewton.errors import ConfigError
from hexnewton.layout import ACTOR_TERMS, ObservationLayout, leg_input_indices
from hexnewton.robot import LEG_NAMES

NUM_LEGS = len(LEG_NAMES)
PER_LEG_MIN_ROWS = 32768  # leg_matmul=auto: six plain GEMMs from this batch size on, one baddbmm below


class SyncFreeGaussian(GaussianDistribution):
    """rsl-rl's Gaussian action distribution with a sampler that never waits for the GPU.

    ``torch.normal(mean, std)`` checks ``std >= 0`` on the host, a device-to-host copy and synchronisation per
    call (two per control step of the rollout, seen in the H100 profile of ``benchmark.py mode=profile``). The
    std here is clamped to a positive range, so ``mean + std * N(0, 1)`` draws from the same distribution.
    """

    def sample(self) -> torch.Tensor:
        with torch.no_grad():
            return self.mean + self.std * torch.randn_like(self.mean)


class StackedLinear(nn.Module):
    """``legs`` independent linear layers on leg-major activations: (legs, batch, fan_in) -> (legs, batch, fan_out)."""

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor):
        super().__init__()
        self.weight = nn.Parameter(weight)  # (legs, fan_in, fan_out)
        self.bias = nn.Parameter(bias)  # (legs, fan_out)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias.unsqueeze(1), h, self.weight)

    def extra_repr(self) -> str:
        legs, fan_in, fan_out = self.weight.shape
        return f"legs={legs}, in_features={fan_in}, out_features={fan_out}"


class LegMLP(nn.Module):
    """``NUM_LEGS`` MLPs with stacked weights: leg ``l`` maps ``x[:, input_indices[l]]`` to its outputs.

    Legs with fewer inputs than the widest are padded with index 0 and a zero mask, so a padded slot
    contributes nothing and receives no gradient from any real input.

    Input: (batch, obs_dim). Output: (batch, NUM_LEGS * outputs_per_leg), leg-major.

    ``matmul``: ``batched`` multiplies all legs in one ``baddbmm`` per layer; ``per_leg`` runs one plain GEMM per
    leg and layer (the same function and parameters); ``auto`` (the default) takes ``per_leg`` for batches of at
    least ``PER_LEG_MIN_ROWS`` rows and ``batched`` below. Measured with ``scripts/benchmark.py mode=legs``: on
    an H100, forward + backward at the update's minibatch of 131072 rows took 3.8 ms per-leg against 15.5 ms
    batched, whose ``baddbmm`` cuBLAS runs in small FP32 tiles (``benchmarks/results/h100/leg_layers.json``); on the
    2-core CPU per-leg was faster at 32768 rows and slower at 4096. At rollout sizes the six GEMMs' 5x more
    operations cost host time (0.6 vs 0.3 ms per learner and step on the CPU with 12 learners of 2 envs), which
    matters when many small learners share a simulator.
    """

    def __init__(
        self,
        input_indices: list[list[int]],
        outputs_per_leg: int,
        hidden_dims: list[int],
        activation: str,
        matmul: str = "auto",
    ):
        super().__init__()
        if matmul not in LEG_MATMULS:
            raise ConfigError(f"unknown leg matmul '{matmul}'; accepted: {list(LEG_MATMULS)}")
        self.matmul = matmul
        self.per_leg_min_rows = PER_LEG_MIN_ROWS  # an attribute, so TorchScript export can read it
        width = max(len(idx) for idx in input_indices)
        index = torch.zeros(len(input_indices), width, dtype=torch.long)
        mask = torch.zeros(len(input_indices), width)
        for leg, idx in enumerate(input_indices):
            index[leg, : len(idx)] = torch.tensor(idx, dtype=torch.long)
            mask[leg, : len(idx)] = 1.0
        self.register_buffer("index", index)
        self.register_buffer("input_mask", mask)
        self.num_legs = len(input_indices)
        self.outputs_per_leg = outputs_per_leg
        self.input_sizes = [len(idx) for idx in input_indices]
        dims = [width, *hidden_dims, outputs_per_leg]
        layers = []
        for layer, (fan_in, fan_out) in enumerate(zip(dims[:-1], dims[1:])):
            # the same default initialisation as nn.Linear, using each leg's real fan-in
            w = torch.empty(self.num_legs, fan_in, fan_out)
            b = torch.empty(self.num_legs, fan_out)
            for leg in range(self.num_legs):
                real_fan_in = self.input_sizes[leg] if layer == 0 else fan_in
                bound = 1.0 / math.sqrt(real_fan_in)
                nn.init.uniform_(w[leg], -bound, bound)
                nn.init.uniform_(b[leg], -bound, bound)
            if layer == 0:
                w = w * mask.unsqueeze(-1)
            layers.append(StackedLinear(w, b))
        self.hidden = nn.ModuleList(layers[:-1])
        self.output = layers[-1]
        self.activation = resolve_nn_activation(activation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.matmul == "per_leg" or (self.matmul == "auto" and x.shape[0] >= self.per_leg_min_rows):
            return self._forward_per_leg(x)
        # leg-major layout (legs, batch, width) so every layer is one batched matmul without copies
        h = x.t()[self.index] * self.input_mask.unsqueeze(-1)  # (legs, width, batch)
        h = h.transpose(1, 2)
        for layer in self.hidden:
            h = self.activation(layer(h))
        h = self.output(h)  # (legs, batch, outputs)
        return h.transpose(0, 1).flatten(1)  # (batch, legs * outputs), leg-major; no batch size baked into exports

    def _forward_per_leg(self, x: torch.Tensor) -> torch.Tensor:
        outputs = []
        for leg in range(self.num_legs):
            h = x[:, self.index[leg]] * self.input_mask[leg]  # padded slots read x[:, 0] and are zeroed
            for layer in self.hidden:
                h = self.activation(torch.addmm(layer.bias[leg], h, layer.weight[leg]))
            outputs.append(torch.addmm(self.output.bias[leg], h, self.output.weight[leg]))
        return torch.cat(outputs, 1)

    def effective_parameter_count(self) -> int:
        """Parameters that can affect an output (padded first-layer weights excluded)."""
        total = sum(p.numel() for p in self.parameters())
        first = self.hidden[0] if len(self.hidden) else self.output
        padded = sum(self.index.shape[1] - n for n in self.input_sizes) * first.weight.shape[2]
        return total - padded


class LegMLPModel(MLPModel):
    """Decentralized controller (actor or per-leg critic) for rsl-rl.

    Args (beyond rsl-rl's ``MLPModel``):
        graph: neighbour graph name (``local``, ``fully_decentral``, ``single_neighbour``, ``two_sides``,
            ``centralized``).
        outputs_per_leg: 3 for an actor (one torque per joint), 1 for a per-leg critic (one value per leg;
            rsl-rl's ``output_dim`` is then ignored and the model returns ``NUM_LEGS`` values).
    """

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: tuple[int, ...] | list[int] = (64, 64),
        activation: str = "tanh",
        obs_normalization: bool = False,
        distribution_cfg: dict | None = None,
        graph: str = "local",
        outputs_per_leg: int = 3,
        leg_matmul: str = "auto",
    ) -> None:
        nn.Module.__init__(self)
        self.obs_groups, self.obs_dim = self._get_obs_dim(obs, obs_groups, obs_set)
        self.layout = ObservationLayout(ACTOR_TERMS)
        if self.obs_groups[0] != "policy" or self.obs_dim < self.layout.dim:
            raise ConfigError(
                f"graph '{graph}' reads the {self.layout.dim}-d hexapod observation layout from group 'policy', but "
                "the "
                f"'{obs_set}' set is {self.obs_groups} with {self.obs_dim} inputs"
            )
        self.graph = graph
        self.input_indices = leg_input_indices(self.layout, graph)
        if distribution_cfg is not None and output_dim != NUM_LEGS * outputs_per_leg:
            raise ConfigError(
                f"the actor must have {NUM_LEGS} x {outputs_per_leg} outputs, the environment wants {output_dim}"
            )
        self.obs_normalization = obs_normalization
        self.obs_normalizer = EmpiricalNormalization(self.obs_dim) if obs_normalization else nn.Identity()
        if distribution_cfg is not None:
            cfg = dict(distribution_cfg)
            self.distribution = resolve_callable(cfg.pop("class_name"))(output_dim, **cfg)
        else:
            self.distribution = None
        self.mlp = LegMLP(self.input_indices, outputs_per_leg, list(hidden_dims), activation, leg_matmul)

    def get_output_log_prob_per_leg(self, outputs: torch.Tensor) -> torch.Tensor:
        """(batch, NUM_LEGS) log-probabilities of each leg's actions under the current distribution."""
        log_prob = self.distribution._distribution.log_prob(outputs)  # (batch, 18)
        return log_prob.view(log_prob.shape[0], NUM_LEGS, -1).sum(-1)

    @property
    def output_entropy_per_leg(self) -> torch.Tensor:
        entropy = self.distribution._distribution.entropy()
        return entropy.view(entropy.shape[0], NUM_LEGS, -1).sum(-1)

    def get_kl_divergence_per_leg(
        self, old_params: tuple[torch.Tensor, ...], new_params: tuple[torch.Tensor, ...]
    ) -> torch.Tensor:
        old_mean, old_std = old_params
        new_mean, new_std = new_params
        kl = torch.distributions.kl_divergence(
            torch.distributions.Normal(old_mean, old_std), torch.distributions.Normal(new_mean, new_std)
        )
        return kl.view(kl.shape[0], NUM_LEGS, -1).sum(-1)

    def per_leg_parameters(self) -> list[tuple[torch.Tensor, int]]:
        """(parameter, legs-dim view size) pairs whose first axis (after a view) indexes the leg."""
        params = [(p, NUM_LEGS) for p in self.mlp.parameters()]
        if self.distribution is not None:
            params += [(p, NUM_LEGS) for p in self.distribution.parameters()]
        return params

    def clip_grad_norm_per_leg(self, max_norm: float) -> torch.Tensor:
        """Clip each leg's gradient norm separately (six independent learners); returns the norms."""
        grads = [(p.grad.view(legs, -1)) for p, legs in self.per_leg_parameters() if p.grad is not None]
        norms = torch.sqrt(sum(g.pow(2).sum(-1) for g in grads))
        scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
        for g in grads:
            g.mul_(scale.unsqueeze(-1))
        return norms


def model_spec(arch: str, graph: str, mode: str, policy_cfg) -> tuple[dict, dict, dict]:
    """rsl-rl ``actor``, ``critic`` and ``obs_groups`` configs for an architecture and training mode."""
    common = {
        "hidden_dims": list(policy_cfg.hidden_dims),
        "activation": policy_cfg.activation,
        "obs_normalization": bool(policy_cfg.obs_normalization),
    }
    distribution = {"class_name": "hexnewton.rl.policies:SyncFreeGaussian", "init_std": float(policy_cfg.init_std)}
    if arch == "centralized":
        actor = {"class_name": "rsl_rl.models:MLPModel", **common, "distribution_cfg": distribution}
        critic = {"class_name": "rsl_rl.models:MLPModel", **common}
        return actor, critic, {"actor": ["policy"], "critic": ["policy"]}
    if arch != "decentralized":
        raise ConfigError(f"unknown arch '{arch}'; accepted: ['centralized', 'decentralized']")
    legs = {"graph": graph, "leg_matmul": str(getattr(policy_cfg, "leg_matmul", "auto"))}
    actor = {
        "class_name": "hexnewton.rl.policies:LegMLPModel",
        **common,
        "distribution_cfg": distribution,
        **legs,
        "outputs_per_leg": 3,
    }
    if mode == "ippo":
        critic = {"class_name": "hexnewton.rl.policies:LegMLPModel", **common, **legs, "outputs_per_leg": 1}
        return actor, critic, {"actor": ["policy"], "critic": ["policy"]}
    if mode == "ctde":
        critic = {"class_name": "rsl_rl.models:MLPModel", **common}
        return actor, critic, {"actor": ["policy"], "critic": ["policy", "privileged"]}
    raise ConfigError(f"unknown mode '{mode}'; accepted: ['ctde', 'ippo']")


def rsl_rl_config(cfg: DictConfig) -> dict:
    """The dict rsl-rl's runner and PPO expect (a fresh copy; rsl-rl pops keys from what it is given): model_spec's
    models and PPOCfg without hexnewton's own keys. Needs no simulator."""
    actor, critic, obs_groups = model_spec(cfg.arch, cfg.graph, cfg.mode, cfg.policy)
    ppo = OmegaConf.to_container(cfg.ppo)
    num_steps = ppo.pop("num_steps_per_env")
    for key in UPDATE_KEYS:  # hexnewton's, not rsl-rl's
        ppo.pop(key, None)
    ppo.pop("adam_eps", None)  # set on the optimizer by HexRunner
    use_ippo = cfg.arch == "decentralized" and cfg.mode == "ippo"
    algorithm = {"class_name": "hexnewton.rl.ippo:IPPO" if use_ippo else "rsl_rl.algorithms:PPO", **ppo}
    return copy.deepcopy(
        {
            "num_steps_per_env": num_steps,
            "save_interval": cfg.save_interval,
            "obs_groups": obs_groups,
            "algorithm": algorithm,
            "actor": actor,
            "critic": critic,
            "run_name": cfg.run_name,
            "check_for_nan": False,  # the environment's non-finite guard resets such envs itself
        }
    )


def build_actor_for_benchmark(arch: str, batch: int, device: str, cfg) -> tuple[nn.Module, TensorDict]:
    """An actor of ``arch`` and a random observation batch, for timing forward + backward."""
    layout = ObservationLayout(ACTOR_TERMS)
    obs = TensorDict({"policy": torch.randn(batch, layout.dim, device=device)}, batch_size=[batch], device=device)
    actor_cfg, _, groups = model_spec(arch, cfg.graph, "ippo", cfg.policy)
    actor_cls = resolve_callable(actor_cfg.pop("class_name"))
    return actor_cls(obs, groups, "actor", NUM_LEGS * 3, **actor_cfg).to(device), obs
