"""Several simulators trained at once (the study's layout: one per training terrain and architecture)."""

import pytest
import torch

from hexnewton.config import load_config
from hexnewton.errors import ConfigError
from hexnewton.rl.multi import build_learners, simulator_to
from hexnewton.rl.training import Simulator, train_simulators


def _simulator(
    arch: str, task: str, seeds: list[int], device: str, rng_seed: int | None, iterations: int = 2, steps: int = 6
) -> Simulator:
    """A simulator of learners with ``seeds``, all of ``arch`` or, for ``arch`` a list, learner k of ``arch[k]``."""
    archs = arch if isinstance(arch, list) else [arch] * len(seeds)
    cfgs = [
        load_config(
            [
                f"device={device}",
                "num_envs=3",
                f"ppo.num_steps_per_env={steps}",
                f"seed={seed}",
                f"arch={one}",
                "env.episode_length=4",
                "env.init_joint_noise=0.05",
            ],
            task=task,
        )
        for seed, one in zip(seeds, archs)
    ]
    env, runners = build_learners(cfgs, [None] * len(cfgs))
    return simulator_to(env, runners, iterations, rng_seed)


def _weights(sim: Simulator) -> list[torch.Tensor]:
    return [p.detach().clone() for r in sim.runners for p in [*r.alg.actor.parameters(), *r.alg.critic.parameters()]]


def _rollout(sim: Simulator, name: str) -> torch.Tensor:
    """One storage field of every learner's last rollout, (learners, steps, envs, ...)."""
    storages = [r.alg.storage for r in sim.runners]
    return torch.stack([s.observations["policy"] if name == "observations" else getattr(s, name) for s in storages])


def test_simulators_trained_together_learn_what_each_learns_alone():
    """Interleaving two simulators' rollouts changes nothing a learner sees: each simulator keeps its own random
    stream and its own envs, so every weight is the same as when the simulator is trained alone."""
    specs = [("centralized", "hexapod_flat", [0, 1], 11), ("decentralized", "hexapod_rough", [0, 1], 12)]
    together = [_simulator(*spec[:3], "cpu", spec[3]) for spec in specs]
    before = [_weights(sim) for sim in together]
    train_simulators(together, batched_updates=True)
    for spec, sim, start in zip(specs, together, before):
        alone = _simulator(*spec[:3], "cpu", spec[3])
        assert all(torch.equal(a, b) for a, b in zip(_weights(alone), start)), "the same initial weights"
        train_simulators([alone], batched_updates=True)
        got, want = _weights(sim), _weights(alone)
        assert not all(torch.equal(a, b) for a, b in zip(got, start)), "training changed the weights"
        assert all(torch.equal(a, b) for a, b in zip(got, want))
        assert [h["env_steps"] for h in sim.runners[0].history] == [h["env_steps"] for h in alone.runners[0].history]


@pytest.mark.gpu
def test_simulators_on_their_own_cuda_streams_record_the_rollouts_of_each_alone():
    """On CUDA each simulator runs on a stream of its own. The physics is not bit-reproducible there (float atomics),
    so one iteration's rollouts are compared: the first step's actions exactly (the simulator's random stream, the
    initial weights), every step's observations and rewards to within what float order changes; a missing
    synchronisation between the streams (actions read before they are written) would differ by far more. The
    rewards get a looser bound: their body-velocity terms follow the contact impulses, where float order shows most
    (on an H200 up to 5.6e-3 apart while the observations stayed within 1e-3), and a rollout read before it was
    written would be off by about the rewards' own size (0.1-0.3 per step)."""
    specs = [("centralized", "hexapod_flat", [0, 1], 11), ("decentralized", "hexapod_rough", [0, 1], 12)]
    together = [_simulator(*spec[:3], "cuda", spec[3], iterations=1) for spec in specs]
    train_simulators(together, batched_updates=True)
    for spec, sim in zip(specs, together):
        alone = _simulator(*spec[:3], "cuda", spec[3], iterations=1)
        train_simulators([alone], batched_updates=True)
        assert torch.equal(_rollout(sim, "actions")[:, 0], _rollout(alone, "actions")[:, 0])
        torch.testing.assert_close(_rollout(sim, "observations"), _rollout(alone, "observations"), rtol=1e-3, atol=1e-3)
        torch.testing.assert_close(_rollout(sim, "rewards"), _rollout(alone, "rewards"), rtol=1e-2, atol=1e-2)


def test_simulators_with_rollouts_of_other_lengths_train_together_as_alone():
    """Variants of a study may collect rollouts of other lengths (their PPO regime): each simulator steps its own."""
    together = [
        _simulator("centralized", "hexapod_flat", [0, 1], "cpu", 11, steps=4),
        _simulator("centralized", "hexapod_flat", [0, 1], "cpu", 12, steps=8),
    ]
    train_simulators(together, batched_updates=True)
    for sim, (seed, steps) in zip(together, ((11, 4), (12, 8))):
        alone = _simulator("centralized", "hexapod_flat", [0, 1], "cpu", seed, steps=steps)
        train_simulators([alone], batched_updates=True)
        assert all(torch.equal(a, b) for a, b in zip(_weights(sim), _weights(alone)))
        assert sim.runners[0].history[-1]["env_steps"] == 2 * 3 * steps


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


def test_many_learners_print_one_progress_line_per_simulator(capsys):
    """Learners trained together print no line each: a simulator prints one for all of them (their iteration, the
    mean and range of their returns, ETA), at its last iteration at least (a run of one learner keeps its own line:
    test_cli)."""
    sims = [
        _simulator("centralized", "hexapod_flat", [0, 1, 2], "cpu", 21, iterations=2),
        _simulator("decentralized", "hexapod_flat", [0, 1], "cpu", 22, iterations=2),
    ]
    train_simulators(sims, batched_updates=True)
    lines = capsys.readouterr().out.strip().splitlines()
    progress = [line for line in lines if " it " in line]
    assert len(progress) == 2, progress  # one per simulator (the last iteration; both take < 10 s here)
    assert progress[0].startswith("[hexapod_flat/centralized, 3 learners] it     2/2 | return")
    assert progress[1].startswith("[hexapod_flat/decentralized, 2 learners] it     2/2")
    assert all("ETA" in line for line in progress)
    assert not any(runner.quiet for sim in sims for runner in sim.runners), "each learner prints again afterwards"


def test_the_progress_line_shows_each_learners_newest_finished_episodes_through_iterations_that_ended_none():
    """Long episodes end in few iterations (1024 steps at 8 per iteration: one in 128), so the simulator's line takes
    each learner's return from the newest iteration in which its episodes ended, and says n/a only before any did."""
    from pathlib import Path
    from types import SimpleNamespace

    from hexnewton.rl.training import _summary_line

    def runner(history):
        return SimpleNamespace(
            history=history,
            log_dir=Path("study/train/flat/centralized_s0"),
            run_cfg=SimpleNamespace(arch="centralized", task="hexapod_flat"),
            current_learning_iteration=len(history),
        )

    timing = {"collect_s": 0.2, "update_s": 0.1}
    first = runner([{"mean_return": 10.0, **timing}, timing, timing])
    second = runner([{"mean_return": 30.0, **timing}, {"mean_return": 20.0, **timing}, timing])
    line = _summary_line(SimpleNamespace(runners=[first, second], totals=[10, 10]), 3.0, 3)
    assert line.startswith("[flat/centralized, 2 learners] it     3/10 | return   15.00 (min 10.0, max 20.0) |")
    none_yet = _summary_line(SimpleNamespace(runners=[runner([timing])], totals=[10]), 1.0, 1)
    assert "| return     n/a |" in none_yet


def test_learners_of_one_kind_on_several_simulators_are_updated_in_one_batch_as_alone():
    """With batched updates the learners of one architecture on several simulators (the study's two training
    terrains) go through one batched update, and each learns what it learns when its simulator trains alone: each
    simulator draws its learners' sample orders from its own random stream, in the order of its own learners."""
    specs = [  # the second simulator's first batch (centralized) is the first simulator's second
        ("decentralized", "hexapod_flat", [0, 1], 11),
        (["centralized", "centralized", "decentralized", "decentralized"], "hexapod_rough", [2, 3, 4, 5], 12),
    ]
    together = [_simulator(*spec[:3], "cpu", spec[3]) for spec in specs]
    train_simulators(together, batched_updates=True)
    batches = [u for sim in together for r in sim.runners for u in r.updates.values()]
    assert sorted(u.K for u in batches) == [2, 4], "a batch of the four decentralized learners, one of two others"
    for spec, sim in zip(specs, together):
        alone = _simulator(*spec[:3], "cpu", spec[3])
        train_simulators([alone], batched_updates=True)
        for got, want in zip(_weights(sim), _weights(alone)):
            torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-7)


def _logged_simulator(log_root, iterations: int) -> Simulator:
    """Two batched centralized learners with logs and a checkpoint after every iteration."""
    cfgs = [
        load_config(
            ["device=cpu", "num_envs=3", "ppo.num_steps_per_env=6", f"seed={seed}", "save_interval=1"],
            task="hexapod_flat",
        )
        for seed in (0, 1)
    ]
    env, runners = build_learners(cfgs, [log_root / f"s{seed}" for seed in (0, 1)])
    return simulator_to(env, runners, iterations, None)  # the process's random stream: the rollout draws from it


def _checkpoint_leaves(path) -> list:
    """Everything a checkpoint holds (parameters, optimizer state, iteration, infos with the random state), flat."""
    return torch.utils._pytree.tree_leaves(torch.load(path, weights_only=False))


def _same(a: list, b: list) -> bool:
    return len(a) == len(b) and all(torch.equal(u, v) if torch.is_tensor(u) else u == v for u, v in zip(a, b))


def test_an_iterations_logs_and_checkpoint_do_not_depend_on_the_next_iteration(tmp_path):
    """The book-keeping of an iteration runs while the next one's rollout does: the checkpoint named by an iteration
    holds that iteration's parameters, optimizer state and random state whether training went on or stopped there,
    and every finished iteration's row is in progress.csv."""
    on = _logged_simulator(tmp_path / "on", 3)
    train_simulators([on], batched_updates=True)
    stop = _logged_simulator(tmp_path / "stop", 2)
    train_simulators([stop], batched_updates=True)
    for seed in (0, 1):
        kept, stopped = (_checkpoint_leaves(tmp_path / run / f"s{seed}" / "model_2.pt") for run in ("on", "stop"))
        assert len(kept) > 10 and _same(kept, stopped)
        assert not _same(kept, _checkpoint_leaves(tmp_path / "on" / f"s{seed}" / "model_3.pt")), "iteration 3 trained"
        rows = (tmp_path / "on" / f"s{seed}" / "progress.csv").read_text().splitlines()
        assert [line.split(",")[0] for line in rows[1:]] == ["1", "2", "3"]


def test_an_interrupted_training_keeps_the_last_finished_iteration(tmp_path, monkeypatch):
    """Ctrl-C in a rollout (where the last iteration's book-keeping is deferred to): that iteration's rows and
    counters are written before the interrupt goes on, so a checkpoint saved then is named by the iteration whose
    parameters it holds."""
    sim = _logged_simulator(tmp_path, 3)
    steps = {"n": 0}
    step = sim.env.step

    def interrupted_step(actions):
        steps["n"] += 1
        if steps["n"] == 6 + 3:  # in iteration 2's rollout, after iteration 1's book-keeping was due
            raise KeyboardInterrupt
        return step(actions)

    monkeypatch.setattr(sim.env, "step", interrupted_step)
    with pytest.raises(KeyboardInterrupt):
        train_simulators([sim], batched_updates=True)
    for runner in sim.runners:
        assert runner.current_learning_iteration == 1
        assert [h["iteration"] for h in runner.history] == [1]
    assert (tmp_path / "s0" / "model_1.pt").is_file() and not (tmp_path / "s0" / "model_2.pt").exists()
