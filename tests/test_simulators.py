"""Several simulators trained at once (the study's layout: one per training terrain and architecture)."""

import pytest
import torch

from hexnewton.config import load_config
from hexnewton.errors import ConfigError
from hexnewton.multi import build_learners, simulator_to
from hexnewton.training import Simulator, train_simulators


def _simulator(arch: str, task: str, seeds: list[int], device: str, rng_seed: int | None) -> Simulator:
    cfgs = [load_config([f"device={device}", "num_envs=3", "ppo.num_steps_per_env=6", f"seed={seed}", f"arch={arch}",
                         "env.episode_length=4", "env.init_joint_noise=0.05"], task=task)
            for seed in seeds]
    env, runners = build_learners(cfgs, [None] * len(cfgs))
    return simulator_to(env, runners, 2, rng_seed)


def _weights(sim: Simulator) -> list[torch.Tensor]:
    return [p.detach().clone() for r in sim.runners for p in [*r.alg.actor.parameters(), *r.alg.critic.parameters()]]


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=pytest.mark.gpu)])
def test_simulators_trained_together_learn_what_each_learns_alone(device):
    """Interleaving two simulators' rollouts (on CUDA: on two streams, their updates at once) changes nothing a learner
    sees: each simulator keeps its own random stream and its own envs."""
    specs = [("centralized", "hexapod_flat", [0, 1], 11), ("decentralized", "hexapod_rough", [0, 1], 12)]
    together = [_simulator(*spec[:3], device, spec[3]) for spec in specs]
    before = [_weights(sim) for sim in together]
    train_simulators(together, batched_updates=True)
    for spec, sim, start in zip(specs, together, before):
        alone = _simulator(*spec[:3], device, spec[3])
        assert all(torch.equal(a, b) for a, b in zip(_weights(alone), start)), "the same initial weights"
        train_simulators([alone], batched_updates=True)
        got, want = _weights(sim), _weights(alone)
        assert not all(torch.equal(a, b) for a, b in zip(got, start)), "training changed the weights"
        if device == "cpu":
            assert all(torch.equal(a, b) for a, b in zip(got, want))
        else:  # the physics' float atomics may differ in the last bits from one run to the next
            for a, b in zip(got, want):
                torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-4)
        assert [h["env_steps"] for h in sim.runners[0].history] == [h["env_steps"] for h in alone.runners[0].history]


def test_a_simulators_random_stream_is_its_own():
    """Two simulators alike but for their rng_seed draw other action noise (learners acting as one group draw from the
    simulator's stream), and so learn other weights."""
    a, b = (_simulator("centralized", "hexapod_flat", [0, 1], "cpu", seed) for seed in (1, 2))
    train_simulators([a, b], batched_updates=True)
    assert not all(torch.equal(x, y) for x, y in zip(_weights(a), _weights(b)))


def test_simulators_trained_together_need_their_own_random_streams():
    sims = [_simulator("centralized", "hexapod_flat", [0], "cpu", None) for _ in range(2)]
    with pytest.raises(ConfigError, match="need an rng_seed each"):
        train_simulators(sims)
