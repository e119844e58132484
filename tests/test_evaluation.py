"""hexnewton.evaluation.episodes.run_episodes: per-env results of the first episode."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import make_env

from hexnewton.evaluation.episodes import run_episodes


class EndingSoon:
    """Zero actions; on its first call it moves the envs' episode counters so they time out after 3, 5, 6 steps."""

    def __init__(self, env):
        self.env, self.calls = env, 0

    def __call__(self, obs):
        if self.calls == 0:
            for i, left in enumerate((3, 5, 6)):
                self.env.episode_length_buf[i] = self.env.max_episode_length - left
        self.calls += 1
        return torch.zeros(self.env.num_envs, self.env.num_actions)


def test_checking_for_the_end_less_often_runs_longer_but_gives_the_same_results(capsys):
    every_step, sparse = make_env(3, action_mode="position", seed=2), make_env(3, action_mode="position", seed=2)
    policy_a, policy_b = EndingSoon(every_step), EndingSoon(sparse)
    results_a, _ = run_episodes(every_step, policy_a, check_every=1, progress_every=2)
    results_b, _ = run_episodes(sparse, policy_b, check_every=4, progress_every=0)
    assert (policy_a.calls, policy_b.calls) == (6, 8)  # stopped as soon as it looked: after step 6 vs step 8
    progress = capsys.readouterr().out.splitlines()  # after steps 2 and 4; step 6 ended the run first
    steps = every_step.max_episode_length
    assert [line.split(":")[0].strip() for line in progress] == [f"step 2/{steps}", f"step 4/{steps}"]
    assert "1 of 3 episodes finished" in progress[1] and all(" s left" in line for line in progress)
    # the counters were moved, so each episode ends at the full length after 3, 5 and 6 control steps
    assert results_a["length"].tolist() == [every_step.max_episode_length] * 3
    assert list(results_a["end_reason"]) == list(results_b["end_reason"]) == ["time_out"] * 3
    for key in ("return", "length", "distance", "mean_velocity"):
        np.testing.assert_array_equal(results_a[key], results_b[key])


def test_evaluation_starts_are_a_sample_and_the_same_for_every_controller():
    """Two controllers' groups of 3 episodes, as the study evaluates them in one simulator."""
    from hexnewton.config import EnvCfg
    from hexnewton.evaluation.episodes import EVAL_INIT_JOINT_NOISE, EVAL_SEED
    from hexnewton.sim.env import HexapodEnv

    env = HexapodEnv(
        EnvCfg(init_joint_noise=EVAL_INIT_JOINT_NOISE), 6, device="cpu", seed=[EVAL_SEED] * 2, group_size=3
    )
    env.reset()
    q = env.joint_positions()
    assert torch.equal(q[:3], q[3:]), "episode i of every controller starts from the same pose"
    assert not torch.equal(q[0], q[1]) and not torch.equal(q[1], q[2]), "the episodes of one controller start apart"
    assert (q[:3] - q[:3].mean(0)).abs().max() <= 2 * EVAL_INIT_JOINT_NOISE


def test_group_policy_stacks_controllers_of_one_architecture_and_acts_as_each_alone():
    """Six controllers on groups of 4 envs (centralized x 2, one with observation normalisation, centralized,
    decentralized x 2): the stacked deterministic actions are each controller's own. The lone centralized one after
    the normalised one is a stack of one (so its actions are rounded as in any stack), the normalised one runs alone."""
    from rsl_rl.utils import resolve_callable
    from tensordict import TensorDict

    from hexnewton.config import PolicyCfg
    from hexnewton.evaluation.episodes import GroupPolicy
    from hexnewton.layout import ObservationLayout
    from hexnewton.rl.policies import model_spec

    dim, group = ObservationLayout().dim, 4

    def actor(arch, seed, obs_normalization=False):
        torch.manual_seed(seed)
        spec = dict(model_spec(arch, "local", "ippo", PolicyCfg())[0])
        template = TensorDict({"policy": torch.randn(2, dim)}, batch_size=[2])
        model = resolve_callable(spec.pop("class_name"))(
            template, {"actor": ["policy"]}, "actor", 18, **{**spec, "obs_normalization": obs_normalization}
        )
        if obs_normalization:  # a normaliser that has seen data, so it changes the input
            model.obs_normalizer.update(torch.randn(64, dim) * 3 + 1)
        return model.eval()

    actors = [
        actor("centralized", 0),
        actor("centralized", 1),
        actor("centralized", 2, obs_normalization=True),
        actor("centralized", 3),
        actor("decentralized", 4),
        actor("decentralized", 5),
    ]
    policy = GroupPolicy(actors, group)
    assert [(lo, hi, params is not None) for lo, hi, params in policy.runs] == [
        (0, 2, True),
        (2, 3, False),
        (3, 4, True),
        (4, 6, True),
    ]
    obs = TensorDict({"policy": torch.randn(len(actors) * group, dim)}, batch_size=[len(actors) * group])
    with torch.inference_mode():
        actions = policy(obs)
        alone = torch.cat([a(obs[k * group : (k + 1) * group]) for k, a in enumerate(actors)])
    assert actions.shape == (len(actors) * group, 18)
    torch.testing.assert_close(actions, alone, rtol=1e-5, atol=1e-6)
    assert not torch.allclose(actions[:group], actions[group : 2 * group])  # the controllers differ


def test_sampled_actions_are_each_controllers_gaussian_with_noise_of_its_own():
    """Stochastic evaluation: a controller's sampled actions are its mean plus its std times noise from its own
    generator, so they are the same beside other controllers as alone, and over many draws have its mean and std."""
    from rsl_rl.utils import resolve_callable
    from tensordict import TensorDict

    from hexnewton.config import PolicyCfg
    from hexnewton.evaluation.episodes import GroupPolicy
    from hexnewton.layout import ObservationLayout
    from hexnewton.rl.policies import model_spec
    from hexnewton.rl.training import action_std

    dim, group = ObservationLayout().dim, 2000

    def actor(seed, init_std):
        torch.manual_seed(seed)
        spec = dict(model_spec("decentralized", "local", "ippo", PolicyCfg(init_std=init_std))[0])
        template = TensorDict({"policy": torch.randn(2, dim)}, batch_size=[2])
        return resolve_callable(spec.pop("class_name"))(template, {"actor": ["policy"]}, "actor", 18, **spec).eval()

    first, second = actor(0, 0.36), actor(1, 0.8)
    obs_one = torch.randn(1, dim).expand(group, dim)
    obs = TensorDict({"policy": torch.cat([obs_one, obs_one])}, batch_size=[2 * group])
    with torch.inference_mode():
        both = GroupPolicy([first, second], group)(obs, stochastic_output=True)
        alone = GroupPolicy([second], group)(obs[group:], stochastic_output=True)
        means = GroupPolicy([first, second], group)(obs)
    torch.testing.assert_close(both[group:], alone, rtol=1e-5, atol=1e-6)
    for k, model in enumerate((first, second)):
        draws, mean = both[k * group : (k + 1) * group], means[k * group]
        assert (draws.mean(0) - mean).abs().max() < 4 * action_std(model).max() / group**0.5
        torch.testing.assert_close(draws.std(0), action_std(model).expand(18), rtol=0.08, atol=0)
    noise_first = (both[:group] - means[:group]) / action_std(first)
    noise_second = (both[group:] - means[group:]) / action_std(second)
    torch.testing.assert_close(noise_first, noise_second, rtol=1e-4, atol=1e-4)  # common random numbers


def test_sampled_actions_are_bit_for_bit_those_of_a_generator_per_controller_seeded_alike():
    """The committed studies' sampled evaluations drew each controller's noise from a generator of its own, all
    seeded with the evaluation seed; one draw shared by all must give the same actions to the last bit, call after
    call, for controllers of both architectures with their own stds."""
    from rsl_rl.utils import resolve_callable
    from tensordict import TensorDict

    from hexnewton.config import PolicyCfg
    from hexnewton.evaluation.episodes import EVAL_SEED, GroupPolicy
    from hexnewton.layout import ObservationLayout
    from hexnewton.rl.policies import model_spec
    from hexnewton.rl.training import action_std

    dim, group = ObservationLayout().dim, 5

    def actor(arch, seed, init_std):
        torch.manual_seed(seed)
        spec = dict(model_spec(arch, "local", "ippo", PolicyCfg(init_std=init_std))[0])
        template = TensorDict({"policy": torch.randn(2, dim)}, batch_size=[2])
        return resolve_callable(spec.pop("class_name"))(template, {"actor": ["policy"]}, "actor", 18, **spec).eval()

    actors = [actor("centralized", 0, 0.5), actor("centralized", 1, 1.0), actor("decentralized", 2, 0.3)]
    policy = GroupPolicy(actors, group)
    generators = [torch.Generator().manual_seed(EVAL_SEED) for _ in actors]
    for _ in range(2):
        obs = TensorDict({"policy": torch.randn(len(actors) * group, dim)}, batch_size=[len(actors) * group])
        with torch.inference_mode():
            sampled = policy(obs, stochastic_output=True)
            means = policy(obs)
            expected = torch.cat(
                [
                    means[k * group : (k + 1) * group]
                    + torch.randn((group, 18), generator=generators[k]) * action_std(actors[k])
                    for k in range(len(actors))
                ]
            )
        assert torch.equal(sampled, expected)


@pytest.mark.slow
def test_a_checkpoint_trained_in_another_checkout_evaluates_from_any_directory(tmp_path):
    """A committed study controller, as a checkpoint whose config names the URDF by the absolute path of the
    checkout that trained it (which does not exist here), evaluated by scripts/evaluate.py from a directory outside
    this checkout: it runs on this checkout's robot, says so, and writes only beside the copied checkpoint."""
    import json

    from conftest import REPO, run_script

    from hexnewton.rl.checkpoints import atomic_torch_save, read_checkpoint

    data = read_checkpoint(REPO / "results" / "study" / "train" / "flat" / "centralized_s0" / "model_157.pt")
    old_home = "/home/someone/old-clone"
    text = data["infos"]["config_yaml"]
    assert "urdf: " in text
    lines = [
        f"  urdf: {old_home}/robots/phantomx/phantomx.urdf" if line.strip().startswith("urdf:") else line
        for line in text.splitlines()
    ]
    data["infos"]["config_yaml"] = "\n".join(lines) + "\n"
    checkpoint = tmp_path / "elsewhere" / "model_157.pt"
    checkpoint.parent.mkdir()
    atomic_torch_save(data, checkpoint)
    result = run_script("evaluate.py", f"checkpoint={checkpoint}", "episodes=2", "env.episode_length=25", cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    assert f"note: URDF '{old_home}/robots/phantomx/phantomx.urdf' does not exist" in result.stdout
    summary = json.loads((checkpoint.parent / "eval" / "model_157_flat.json").read_text())
    assert summary["episodes"] == 2 and summary["mean_length"] == 25 and summary["mean_distance"] > 0
