"""SHAC (algorithm=shac): its critic targets, the direction of its actor step, what it does with non-finite
gradients and with a horizon too long for memory, and its checkpoints (which play and evaluate like PPO's)."""

from types import SimpleNamespace

import pytest
import torch

from hexnewton.config import load_config
from hexnewton.errors import ConfigError

FAST = ["task=hexapod_flat", "device=cpu", "shac.substep=0.001", "env.init_joint_noise=0.05"]
"""1 ms substeps (40 per control step): a quarter of the default's work, stable over the few steps tested here."""


def _trainer(*overrides: str, log_dir=None):
    from hexnewton.rl.shac import SHACTrainer

    cfg = load_config([*FAST, "algorithm=shac", *overrides])
    torch.manual_seed(0)
    return SHACTrainer(cfg, log_dir)


def _targets(rewards, next_values, dones, gamma, lam):
    from hexnewton.rl.shac import SHACTrainer

    owner = SimpleNamespace(cfg=SimpleNamespace(gamma=gamma, lam=lam))
    samples = {
        "rewards": torch.tensor(rewards).view(-1, 1),
        "next_values": torch.tensor(next_values).view(-1, 1),
        "dones": torch.tensor(dones).view(-1, 1),
    }
    return SHACTrainer.critic_targets(owner, samples).flatten().tolist()


def test_td_lambda_targets_are_one_step_at_lambda_0_and_monte_carlo_at_lambda_1():
    r, v = [1.0, 2.0, 3.0], [10.0, 20.0, 30.0]
    none = [False, False, False]
    assert _targets(r, v, none, 0.5, 0.0) == pytest.approx([1 + 0.5 * 10, 2 + 0.5 * 20, 3 + 0.5 * 30])
    # lambda 1: the discounted rewards to the horizon's end, bootstrapped there by its last value
    assert _targets(r, v, none, 0.5, 1.0) == pytest.approx([1 + 0.5 * (2 + 0.5 * (3 + 0.5 * 30)), 2 + 0.5 * 18, 18])
    # an episode that ends at step 0 takes nothing from the next episode's rewards
    assert _targets(r, v, [True, False, False], 0.5, 1.0)[0] == pytest.approx(1 + 0.5 * 10)


def test_the_actor_step_lowers_the_horizon_loss_it_was_taken_on():
    """The gradient through the physics points downhill: from the same states and the same action noise, the loss
    after a small step along -gradient is lower than before (a wrong sign or a broken chain raises it)."""
    trainer = _trainer("arch=decentralized", "num_envs=2", "shac.horizon=3")
    start = (trainer.joint_q, trainer.joint_qd, trainer.body_q, trainer.last_action, trainer.episode_step.clone())
    noise = trainer.noise.get_state()

    def horizon_loss():
        trainer.joint_q, trainer.joint_qd, trainer.body_q, trainer.last_action = start[:4]
        trainer.episode_step = start[4].clone()
        trainer.noise.set_state(noise)
        return trainer.rollout(3)[0]

    loss = horizon_loss()
    params = [p for p in trainer.actor.parameters() if p.requires_grad]
    grads = torch.autograd.grad(loss, params, allow_unused=True)
    assert all(g is None or torch.isfinite(g).all() for g in grads)
    norm = torch.sqrt(sum((g * g).sum() for g in grads if g is not None))
    assert norm > 0
    with torch.no_grad():
        for p, g in zip(params, grads):
            if g is not None:
                p -= 0.02 * g / norm
        after = horizon_loss()
    assert float(after) < float(loss.detach())


def test_an_env_whose_state_turns_non_finite_is_named_its_gradient_not_applied_and_it_is_reset(capsys):
    trainer = _trainer("arch=centralized", "num_envs=2", "shac.horizon=2")
    trainer.joint_qd = trainer.joint_qd.clone()
    trainer.joint_qd[1, 7] = float("nan")
    before = [p.detach().clone() for p in trainer.actor.parameters()]
    loss, samples = trainer.rollout(2)
    norm, bad_envs, applied = trainer.update_actor(loss)
    assert bad_envs == [1] and applied and norm > 0
    assert samples["terminals"][0].tolist() == [False, True]  # env 1 ended at once; env 0 went on
    assert torch.isfinite(trainer.joint_qd).all()  # reset standing
    after = list(trainer.actor.parameters())
    assert all(torch.isfinite(p).all() for p in after)
    assert any(not torch.equal(a, b) for a, b in zip(after, before))  # env 0's gradient was applied


def test_an_update_whose_gradient_is_non_finite_is_skipped_and_counted():
    trainer = _trainer("arch=centralized", "num_envs=1", "shac.horizon=1", "max_iterations=1")
    before = [p.detach().clone() for p in trainer.actor.parameters()]
    poisoned = sum(p.sum() for p in trainer.actor.parameters()) * float("inf")
    norm, _, applied = trainer.update_actor(poisoned)
    assert not applied
    assert all(torch.equal(a, b) for a, b in zip(trainer.actor.parameters(), before))


def test_a_horizon_too_long_for_memory_is_refused_with_the_estimate(monkeypatch):
    """The graph is measured per env and control step (a few KiB: 2 envs x 4096 steps need tens of MiB); with 16 MiB
    free the run is refused before its first step, with 64 GiB it is not."""
    from hexnewton.rl import shac

    trainer = _trainer("arch=decentralized", "num_envs=2", "shac.horizon=4096")
    monkeypatch.setattr(shac, "available_memory", lambda device: 16 * 2**20)
    with pytest.raises(
        ConfigError,
        match=r"shac.horizon=4096 with 2 envs needs about .* GiB of autograd graph "
        r"\(.* KiB per env and control step, measured\), more than 0.8 of the 0.02 GiB free on cpu",
    ):
        trainer.learn(1)
    assert trainer.current_learning_iteration == 0
    monkeypatch.setattr(shac, "available_memory", lambda device: 64 * 2**30)
    per_env_step = trainer.check_memory()
    assert 16 * 2**20 < per_env_step * 2 * 4096 < 0.8 * 64 * 2**30


def test_what_shac_cannot_train_on_is_refused_in_one_line():
    with pytest.raises(ConfigError, match="algorithm=shac does not support env.terrain.name=rough"):
        _trainer("env.terrain.name=rough")
    with pytest.raises(ConfigError, match=r"does not support env.perturb.\* \(the differentiable robot has no"):
        _trainer("env.perturb.push_impulse=1.0")
    with pytest.raises(ConfigError, match=r"unknown algorithm 'sac'; accepted: \['ppo', 'shac'\]"):
        load_config([*FAST, "algorithm=sac"])
    with pytest.raises(ConfigError, match=r"shac.gamma must lie in \(0, 1\], got 1.5"):
        load_config([*FAST, "algorithm=shac", "shac.gamma=1.5"])


def test_a_shac_run_logs_saves_resumes_and_its_checkpoint_plays_like_a_ppo_one(tmp_path):
    from hexnewton.evaluation.episodes import load_actor
    from hexnewton.rl.train import main
    from hexnewton.sim.env import HexapodEnv

    common = [*FAST, "algorithm=shac", "arch=decentralized", "num_envs=1", "shac.horizon=2", f"log_root={tmp_path}"]
    assert main([*common, "run_name=r", "max_iterations=1"]) == 0
    run = tmp_path / "hexapod_flat" / "r"
    assert (run / "model_1.pt").is_file() and any(run.glob("events.out.tfevents.*"))
    assert main([f"resume={run}", "max_iterations=2"]) == 0
    rows = (run / "progress.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2"] and rows[2].split(",")[1] == "4"
    cfg = load_config(["task=hexapod_flat", "device=cpu"])
    env = HexapodEnv(cfg.env, 1, device="cpu", seed=0)
    obs = env.get_observations()
    actor = load_actor(run / "model_2.pt", obs, "cpu")
    with torch.no_grad():
        actions = actor(obs)
    assert actions.shape == (1, 18) and torch.isfinite(actions).all()
