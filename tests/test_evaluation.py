"""hexnewton.evaluation.run_episodes: per-env results of the first episode."""

from __future__ import annotations

import numpy as np
import torch

from conftest import make_env
from hexnewton.evaluation import run_episodes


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


def test_checking_for_the_end_less_often_runs_longer_but_gives_the_same_results():
    every_step, sparse = make_env(3, action_mode="position", seed=2), make_env(3, action_mode="position", seed=2)
    policy_a, policy_b = EndingSoon(every_step), EndingSoon(sparse)
    results_a, _ = run_episodes(every_step, policy_a, check_every=1)
    results_b, _ = run_episodes(sparse, policy_b, check_every=4)
    assert (policy_a.calls, policy_b.calls) == (6, 8)  # stopped as soon as it looked: after step 6 vs step 8
    # the counters were moved, so each episode ends at the full length after 3, 5 and 6 control steps
    assert results_a["length"].tolist() == [every_step.max_episode_length] * 3
    assert list(results_a["end_reason"]) == list(results_b["end_reason"]) == ["time_out"] * 3
    for key in ("return", "length", "distance", "mean_velocity"):
        np.testing.assert_array_equal(results_a[key], results_b[key])


def test_evaluation_starts_are_a_sample_and_the_same_for_every_controller():
    """Two controllers' groups of 3 episodes, as the study evaluates them in one simulator."""
    from hexnewton.config import EnvCfg
    from hexnewton.env import HexapodEnv
    from hexnewton.evaluation import EVAL_INIT_JOINT_NOISE, EVAL_SEED

    env = HexapodEnv(EnvCfg(init_joint_noise=EVAL_INIT_JOINT_NOISE), 6, device="cpu", seed=[EVAL_SEED] * 2, group_size=3)
    env.reset()
    q = env.joint_positions()
    assert torch.equal(q[:3], q[3:]), "episode i of every controller starts from the same pose"
    assert not torch.equal(q[0], q[1]) and not torch.equal(q[1], q[2]), "the episodes of one controller start apart"
    assert (q[:3] - q[:3].mean(0)).abs().max() <= 2 * EVAL_INIT_JOINT_NOISE
