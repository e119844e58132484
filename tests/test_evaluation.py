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
