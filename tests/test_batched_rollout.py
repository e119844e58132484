"""Learners acting as one group record what each learner's own act/process_env_step/compute_returns would."""

import functools

import pytest
import torch

from hexnewton.config import load_config
from hexnewton.rl.batched_rollout import learner_groups
from hexnewton.rl.ippo import IPPO
from hexnewton.rl.multi import build_learners
from hexnewton.rl.training import train_learners

STEPS = 6


def _learners(specs, device="cpu", extra=()):
    """Learners (arch, mode, seed) on one simulator of 3 envs each; short episodes so time-outs happen; ``extra``:
    further overrides."""
    cfgs = [
        load_config(
            [
                f"device={device}",
                "num_envs=3",
                f"ppo.num_steps_per_env={STEPS}",
                f"seed={seed}",
                f"arch={arch}",
                f"mode={mode}",
                "env.episode_length=4",
                "env.init_joint_noise=0.05",
                *extra,
            ]
        )
        for arch, mode, seed in specs
    ]
    env, runners = build_learners(cfgs, [None] * len(cfgs))
    bounds = [(k * env.group_size, (k + 1) * env.group_size) for k in range(len(runners))]
    return env, runners, bounds


def test_groups_are_runs_of_neighbours_of_one_kind():
    env, runners, bounds = _learners(
        [
            ("centralized", "ippo", 0),
            ("centralized", "ippo", 1),
            ("decentralized", "ippo", 2),
            ("decentralized", "ctde", 3),
            ("decentralized", "ctde", 4),
        ]
    )
    groups = learner_groups([r.alg for r in runners], bounds)
    assert [members for members, _ in groups] == [[0, 1], [2], [3, 4]]
    assert [group is None for _, group in groups] == [False, True, False]
    assert (groups[0][1].lo, groups[0][1].hi) == (0, 6) and (groups[2][1].lo, groups[2][1].hi) == (9, 15)


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=pytest.mark.gpu)])
def test_group_records_what_each_learner_would(device):
    env, runners, bounds = _learners(
        [
            ("centralized", "ippo", 0),
            ("centralized", "ippo", 1),
            ("decentralized", "ippo", 2),
            ("decentralized", "ippo", 3),
        ],
        device,
    )
    groups = [g for _, g in learner_groups([r.alg for r in runners], bounds)]
    assert all(g is not None for g in groups) and len(groups) == 2
    obs = env.get_observations()
    rewards_seen, time_outs_seen, dones_seen = [], [], []
    with torch.inference_mode():
        for g in groups:
            g.refresh()
        for _ in range(STEPS):
            actions = torch.cat([g.act(obs[g.lo : g.hi]) for g in groups])
            obs, rewards, dones, extras = env.step(actions)
            for g in groups:
                g.process_env_step(rewards[g.lo : g.hi], dones[g.lo : g.hi], extras["time_outs"][g.lo : g.hi])
            rewards_seen.append(rewards.clone())
            time_outs_seen.append(extras["time_outs"].clone())
            dones_seen.append(dones.clone())
        for g in groups:
            g.compute_returns(obs[g.lo : g.hi])
    assert any(t.any() for t in time_outs_seen), "the test needs a time-out to check the bootstrapping"

    for k, runner in enumerate(runners):
        alg, st = runner.alg, runner.alg.storage
        lo, hi = bounds[k]
        assert st.step == STEPS
        per_leg = isinstance(alg, IPPO)
        with torch.inference_mode():
            for t in range(STEPS):
                step_obs = st.observations[t]
                mean = alg.actor(step_obs)
                assert torch.allclose(st.distribution_params[0][t], mean, atol=1e-5)
                values = alg.critic(step_obs)
                assert torch.allclose(st.values[t], values, atol=1e-5)
                alg.actor(step_obs, stochastic_output=True)  # sets the distribution for the log-probability
                assert torch.allclose(
                    st.distribution_params[1][t], alg.actor.output_distribution_params[1].expand_as(mean)
                )
                log_prob = (
                    alg.actor.get_output_log_prob_per_leg(st.actions[t])
                    if per_leg
                    else alg.actor.get_output_log_prob(st.actions[t])
                )
                assert torch.allclose(st.actions_log_prob[t], log_prob.view_as(st.actions_log_prob[t]), atol=1e-4)
                reward = rewards_seen[t][lo:hi].view(-1, 1) + alg.gamma * values * time_outs_seen[t][lo:hi].view(-1, 1)
                assert torch.allclose(st.rewards[t], reward.expand_as(st.rewards[t]), atol=1e-5)
                assert torch.equal(st.dones[t].view(-1).bool(), dones_seen[t][lo:hi].bool())
            returns, advantages = st.returns.clone(), st.advantages.clone()
            alg.compute_returns(obs[lo:hi])  # the learner's own GAE on the same records
        assert torch.allclose(returns, st.returns, atol=1e-4)
        assert torch.allclose(advantages, st.advantages, atol=1e-4)
        assert advantages.abs().sum() > 0


def test_a_group_refreshes_into_its_tensors_and_a_captured_rollout_needs_every_learner_in_a_group():
    """What a captured rollout relies on: the group's stacked parameters stay the same tensors from one refresh to
    the next and follow the learners' new values; ppo.cuda_graph_rollout is refused where a learner acts alone, and
    on the CPU the rollout runs eagerly."""
    from hexnewton.errors import ConfigError

    env, runners, bounds = _learners(
        [("centralized", "ippo", 0), ("centralized", "ippo", 1)], extra=["ppo.cuda_graph_rollout=true"]
    )
    [(_, group)] = learner_groups([r.alg for r in runners], bounds)
    with torch.inference_mode():
        group.refresh()
    held, std = dict(group.actor_params), group.std
    name, param = next(iter(runners[1].alg.actor.mlp.named_parameters()))
    with torch.no_grad():
        param.add_(1.0)  # as an update moves it
    with torch.inference_mode():
        group.refresh()
    assert all(group.actor_params[n] is held[n] for n in held) and group.std is std
    assert torch.equal(group.actor_params[name][1], param.detach())
    with pytest.raises(ConfigError, match="ppo.cuda_graph_rollout=true needs every learner to act in a batched group"):
        train_learners(runners, env, 1, batched_updates=False)
    train_learners(runners, env, 1, batched_updates=True)
    assert [r.current_learning_iteration for r in runners] == [1, 1]


def test_a_rollout_is_captured_at_the_second_iteration_replayed_after_and_eager_once_a_group_breaks_up(
    monkeypatch, capsys
):
    """When a simulator's rollout replays a captured graph (the decision alone; the capture is CUDA's, so it is
    stood in for here): never the first rollout, captured once at the second, replayed while the same groups act,
    and eager once a learner of a group has stopped (it then acts alone) or a capture has failed."""
    from hexnewton.rl import training

    env, runners, _ = _learners(
        [("centralized", "ippo", s) for s in range(2)] + [("decentralized", "ippo", s) for s in range(2)],
        extra=["ppo.cuda_graph_rollout=true"],
    )
    trainee = training._Trainee(training.Simulator(env, runners, [3, 1, 3, 3]), batched_updates=True)
    trainee.cuda = True
    captured = []

    def capture(plan):
        captured.append(plan)
        trainee.rollout_graph = object()

    monkeypatch.setattr(trainee, "_capture_rollout", capture)
    assert not trainee.replays(trainee.plan(0)), "the first rollout runs eagerly"
    trainee.eager_rollouts += 1
    assert trainee.replays(trainee.plan(0)) and len(captured) == 1
    assert trainee.replays(trainee.plan(0)) and len(captured) == 1, "the same groups: replayed, not captured again"
    assert not trainee.replays(trainee.plan(1)), "learner 1 has stopped: learner 0 acts alone, eagerly"
    # a capture that fails leaves the rollouts eager, the records' position where it was, and says so once

    def refused(plan):
        for _, group in plan:
            group.algs[0].storage.step = 3  # part of a recording
        raise RuntimeError("operation not permitted when stream is capturing\nmore")

    trainee.rollout_graph = None
    monkeypatch.setattr(trainee, "_capture_rollout", refused)
    assert not trainee.replays(trainee.plan(0)) and not trainee.graph_rollout
    assert all(r.alg.storage.step == 0 for r in runners)
    assert "capturing the rollout as a CUDA graph failed (operation not permitted when stream is capturing)" in (
        capsys.readouterr().err
    )
    assert not trainee.replays(trainee.plan(0))


def test_batched_training_with_learners_that_stop_early():
    env, runners, bounds = _learners(
        [
            ("centralized", "ippo", 0),
            ("centralized", "ippo", 1),
            ("decentralized", "ippo", 2),
            ("decentralized", "ippo", 3),
        ]
    )
    before = [[p.detach().clone() for p in r.alg.actor.parameters()] for r in runners]
    train_learners(runners, env, [2, 1, 2, 2], batched_updates=True)  # learner 1 stops after its first iteration
    assert [r.current_learning_iteration for r in runners] == [2, 1, 2, 2]
    for runner, start in zip(runners, before):
        params = list(runner.alg.actor.parameters())
        assert all(torch.isfinite(p).all() for p in params)
        assert not all(torch.equal(a, b) for a, b in zip(params, start)), "every learner learned"


@pytest.mark.parametrize("arch", ["centralized", "decentralized"])
def test_stacked_forward_is_the_vmapped_functional_call(arch):
    """The group's batched forward (plain batched matrix products over the learners) is what vmap of each network's
    functional call gives, actor and critic, for learners with different parameters; a module of another kind goes
    through vmap itself."""
    from hexnewton.rl.batched_rollout import stacked_forward, stacked_params, vmapped_forward
    from hexnewton.rl.batched_update import model_inputs

    env, runners, _ = _learners([(arch, "ippo", seed) for seed in range(3)])
    obs = env.get_observations()
    for role in ("actor", "critic"):
        modules = [getattr(r.alg, role).mlp for r in runners]
        params = stacked_params(modules)
        width = model_inputs(getattr(runners[0].alg, role), obs).shape[-1]
        inputs = torch.randn(3, 5, width)
        got = stacked_forward(modules[0])(params, inputs)
        want = vmapped_forward(modules[0])(params, inputs)
        assert got.shape == want.shape and got.shape[:2] == (3, 5)
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
        assert not torch.allclose(got[0], got[1]), "each learner's own parameters"
    other = torch.nn.Sequential(torch.nn.Linear(4, 2), torch.nn.LayerNorm(2))  # LayerNorm has parameters
    assert not isinstance(stacked_forward(other), functools.partial)
