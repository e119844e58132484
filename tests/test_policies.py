"""Policies: neighbourhood masks, parameter counts, log-probabilities, PPO/IPPO updates, export."""

import copy

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from rsl_rl.env import VecEnv
from rsl_rl.runners import OnPolicyRunner
from tensordict import TensorDict

from hexnewton.config import PolicyCfg, PPOCfg
from hexnewton.errors import ConfigError
from hexnewton.layout import NEIGHBOUR_GRAPHS, ObservationLayout, leg_input_indices
from hexnewton.rl.policies import LegMLPModel, model_spec
from hexnewton.robot import LEG_NAMES

LAYOUT = ObservationLayout()
GAUSSIAN = {"class_name": "rsl_rl.modules:GaussianDistribution", "init_std": 0.5}


def obs_batch(n=8, dim=LAYOUT.dim, privileged=False):
    data = {"policy": torch.randn(n, dim)}
    if privileged:
        data["privileged"] = torch.randn(n, 7)
    return TensorDict(data, batch_size=[n])


def leg_actor(graph="local", **kw):
    return LegMLPModel(obs_batch(), {"actor": ["policy"]}, "actor", 18, distribution_cfg=GAUSSIAN, graph=graph, **kw)


@pytest.mark.parametrize("graph", sorted(NEIGHBOUR_GRAPHS))
def test_each_leg_depends_exactly_on_its_neighbourhood(graph):
    torch.manual_seed(0)
    model = leg_actor(graph)
    views = leg_input_indices(LAYOUT, graph)
    x = torch.randn(16, LAYOUT.dim, requires_grad=True)
    out = model.mlp(x).view(16, 6, 3)
    for leg in range(6):
        (grad,) = torch.autograd.grad(out[:, leg].sum(), x, retain_graph=True)
        used = grad.abs().sum(0) > 0
        inside = torch.zeros(LAYOUT.dim, dtype=torch.bool)
        inside[views[leg]] = True
        assert torch.all(grad[:, ~inside] == 0.0), f"{LEG_NAMES[leg]} reads inputs outside its neighbourhood"
        assert torch.all(used[inside]), f"{LEG_NAMES[leg]} ignores inputs of its neighbourhood"


def test_parameter_counts():
    central = model_spec("centralized", "local", "ippo", PolicyCfg())[0]
    cls = central.pop("class_name")
    from rsl_rl.utils import resolve_callable

    actor = resolve_callable(cls)(obs_batch(), {"actor": ["policy"]}, "actor", 18, **central)
    expected_central = 84 * 64 + 64 + 64 * 64 + 64 + 64 * 18 + 18
    assert sum(p.numel() for p in actor.mlp.parameters()) == expected_central
    leg = leg_actor("local")
    assert sum(p.numel() for p in leg.mlp.parameters()) == 6 * (42 * 64 + 64 + 64 * 64 + 64 + 64 * 3 + 3)
    assert leg.mlp.effective_parameter_count() == 6 * (42 * 64 + 64 + 64 * 64 + 64 + 64 * 3 + 3)
    # a graph with unequal neighbourhoods pads; the padding holds no effective parameters
    two = leg_actor("two_sides")
    sizes = [len(v) for v in leg_input_indices(LAYOUT, "two_sides")]
    assert two.mlp.effective_parameter_count() == sum(n * 64 + 64 + 64 * 64 + 64 + 64 * 3 + 3 for n in sizes)


def test_joint_log_prob_is_sum_of_leg_log_probs():
    model = leg_actor()
    obs = obs_batch(32)
    actions = model(obs, stochastic_output=True)
    joint = model.get_output_log_prob(actions)
    per_leg = model.get_output_log_prob_per_leg(actions)
    assert per_leg.shape == (32, 6)
    assert torch.allclose(per_leg.sum(-1), joint, atol=1e-5)


def test_unknown_graph_and_layout_mismatch():
    with pytest.raises(ConfigError, match="unknown neighbour graph 'ring'"):
        leg_actor("ring")
    with pytest.raises(ConfigError, match="84-d"):
        LegMLPModel(obs_batch(dim=40), {"actor": ["policy"]}, "actor", 18, distribution_cfg=GAUSSIAN)
    with pytest.raises(ConfigError, match="unknown mode"):
        model_spec("decentralized", "local", "mappo", PolicyCfg())
    with pytest.raises(ConfigError, match="unknown arch"):
        model_spec("modular", "local", "ippo", PolicyCfg())


# --- PPO end-to-end on a small dummy VecEnv -------------------------------------------------------------


class DummyHexEnv(VecEnv):
    """A linear system with the hexapod's observation and action sizes. The reward is a leg's first action
    (``rewarded_leg``), so only that leg can influence it."""

    def __init__(self, num_envs=64, rewarded_leg=None, seed=0, device="cpu"):
        self.num_envs, self.num_actions, self.max_episode_length = num_envs, 18, 50
        self.device, self.cfg = torch.device(device), {}
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.rewarded_leg = rewarded_leg
        self.gen = torch.Generator().manual_seed(seed)  # on the CPU, so a device gets the same numbers
        self.obs = torch.randn(num_envs, LAYOUT.dim, generator=self.gen).to(device)

    def get_observations(self):
        return TensorDict(
            {"policy": self.obs.clone(), "privileged": self.obs[:, :7].clone()},
            batch_size=[self.num_envs],
            device=self.device,
        )

    def step(self, actions):
        self.episode_length_buf += 1
        dones = (self.episode_length_buf >= self.max_episode_length).long()
        self.episode_length_buf[dones.bool()] = 0
        if self.rewarded_leg is None:
            reward = -actions.pow(2).mean(-1)
        else:
            reward = actions[:, 3 * self.rewarded_leg]
        self.obs = 0.9 * self.obs + 0.1 * torch.randn(self.num_envs, LAYOUT.dim, generator=self.gen).to(self.device)
        return self.get_observations(), reward, dones, {"time_outs": dones.clone()}


def runner_for(arch, mode, env, leg_matmul="batched", device="cpu", **ppo_overrides):
    from hexnewton.rl.policies import rsl_rl_config

    policy = OmegaConf.merge(OmegaConf.structured(PolicyCfg), {"leg_matmul": leg_matmul})
    cfg = OmegaConf.create(
        {
            "arch": arch,
            "graph": "local",
            "mode": mode,
            "save_interval": 100,
            "run_name": None,
            "policy": policy,
            "ppo": OmegaConf.merge(OmegaConf.structured(PPOCfg), {"num_steps_per_env": 8, **ppo_overrides}),
        }
    )
    return OnPolicyRunner(env, rsl_rl_config(cfg), log_dir=None, device=device)


@pytest.mark.parametrize("arch,mode", [("centralized", "ippo"), ("decentralized", "ctde"), ("decentralized", "ippo")])
def test_ppo_iterations_run_and_change_parameters(arch, mode):
    torch.manual_seed(0)
    runner = runner_for(arch, mode, DummyHexEnv())
    before = copy.deepcopy(runner.alg.actor.state_dict())
    runner.learn(2)
    after = runner.alg.actor.state_dict()
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert changed, "PPO did not update the actor"
    assert all(torch.isfinite(v).all() for v in after.values())


def test_ippo_leg_updates_use_only_their_own_advantage():
    torch.manual_seed(0)
    env = DummyHexEnv(rewarded_leg=2)
    runner = runner_for("decentralized", "ippo", env, num_learning_epochs=1, num_mini_batches=1, schedule="fixed")
    alg = runner.alg
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(8):
            actions = alg.act(obs)
            obs, rewards, dones, extras = env.step(actions)
            alg.process_env_step(obs, rewards, dones, extras)
        alg.compute_returns(obs)
    # keep only leg 2's advantage: every other leg must then leave its actor weights untouched
    mask = torch.zeros(6)
    mask[2] = 1.0
    alg.storage.advantages = alg.storage.advantages * mask
    before = [p.detach().clone() for p in alg.actor.mlp.parameters()]
    alg.update()
    for p0, p1 in zip(before, alg.actor.mlp.parameters()):
        moved = (p1.detach() - p0).flatten(1).abs().sum(1)
        assert moved[2] > 0
        assert torch.all(moved[[0, 1, 3, 4, 5]] == 0)


def test_exported_models_match_torch():
    import onnx
    from onnx.reference import ReferenceEvaluator

    torch.manual_seed(0)
    for arch in ("centralized", "decentralized"):
        runner = runner_for(arch, "ippo", DummyHexEnv())
        policy = runner.alg.get_policy()
        obs = obs_batch(5)
        expected = policy(obs).detach()
        jit = torch.jit.script(policy.as_jit())
        assert torch.allclose(jit(obs["policy"]), expected, atol=1e-5)
        import pathlib
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            runner.export_policy_to_onnx(tmp, "policy.onnx")
            model = onnx.load(str(pathlib.Path(tmp) / "policy.onnx"))
            evaluator = ReferenceEvaluator(model)
            # rsl-rl exports for one observation at a time (batch 1), as a robot runs it
            got = np.concatenate([evaluator.run(None, {"obs": row[None].numpy()})[0] for row in obs["policy"]])
        assert np.allclose(got, expected.numpy(), atol=1e-5), arch


def test_sync_free_gaussian_draws_the_same_distribution_without_gradients():
    from hexnewton.rl.policies import SyncFreeGaussian

    torch.manual_seed(0)
    dist = SyncFreeGaussian(18, init_std=0.3)
    mean = torch.linspace(-1.0, 1.0, 18).repeat(20000, 1).requires_grad_()
    dist.update(mean)
    samples = dist.sample()
    assert samples.shape == mean.shape and not samples.requires_grad
    assert torch.allclose(samples.mean(0), mean[0].detach(), atol=0.01)
    assert torch.allclose(samples.std(0), torch.full((18,), 0.3), rtol=0.03)
    reference = torch.distributions.Normal(mean.detach(), 0.3).sample()
    assert abs(reference.std().item() - samples.std().item()) < 0.01  # same spread as torch's sampler


@pytest.mark.parametrize("graph", ["local", "single_neighbour", "centralized"])
def test_per_leg_matmul_is_the_same_network_as_the_batched_one(graph):
    from hexnewton.layout import ACTOR_TERMS, ObservationLayout, leg_input_indices
    from hexnewton.rl.policies import LegMLP

    indices = leg_input_indices(ObservationLayout(ACTOR_TERMS), graph)
    torch.manual_seed(0)
    batched = LegMLP(indices, 3, [64, 64], "tanh", matmul="batched")
    per_leg = LegMLP(indices, 3, [64, 64], "tanh", matmul="per_leg")
    per_leg.load_state_dict(batched.state_dict())
    x = torch.randn(32, ObservationLayout(ACTOR_TERMS).dim)
    out_b, out_p = batched(x), per_leg(x)
    assert torch.allclose(out_b, out_p, atol=1e-6)
    out_b.square().sum().backward()
    out_p.square().sum().backward()
    for (name, p_b), p_p in zip(batched.named_parameters(), per_leg.parameters()):
        assert torch.allclose(p_b.grad, p_p.grad, atol=1e-5), name


def test_auto_leg_matmul_takes_per_leg_gemms_from_the_row_threshold_on(monkeypatch):
    from hexnewton.layout import ACTOR_TERMS, ObservationLayout, leg_input_indices
    from hexnewton.rl import policies

    monkeypatch.setattr(policies, "PER_LEG_MIN_ROWS", 16)
    indices = leg_input_indices(ObservationLayout(ACTOR_TERMS), "local")
    torch.manual_seed(0)
    auto = policies.LegMLP(indices, 3, [64, 64], "tanh")
    batched = policies.LegMLP(indices, 3, [64, 64], "tanh", matmul="batched")
    batched.load_state_dict(auto.state_dict())
    assert auto.matmul == "auto"
    calls = []
    per_leg = auto._forward_per_leg
    monkeypatch.setattr(auto, "_forward_per_leg", lambda x: calls.append(x.shape[0]) or per_leg(x))
    for rows in (8, 15, 16, 40):
        x = torch.randn(rows, ObservationLayout(ACTOR_TERMS).dim)
        assert torch.allclose(auto(x), batched(x), atol=1e-6)
    assert calls == [16, 40]


def test_unknown_leg_matmul_is_refused():
    from hexnewton.config import load_config

    with pytest.raises(ConfigError, match="policy.leg_matmul 'fast'.*auto.*batched.*per_leg"):
        load_config(["policy.leg_matmul=fast"])


def test_matmul_precision_is_applied_and_checked():
    from hexnewton.config import load_config
    from hexnewton.rl.training import build_training

    with pytest.raises(ConfigError, match="policy.matmul_precision 'fp16'.*highest.*high.*medium"):
        load_config(["policy.matmul_precision=fp16"])
    try:
        build_training(load_config(["device=cpu", "num_envs=2", "policy.matmul_precision=high"]), log_dir=None)
        assert torch.get_float32_matmul_precision() == "high"
    finally:
        torch.set_float32_matmul_precision("highest")
