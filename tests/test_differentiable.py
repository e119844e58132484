"""The differentiable robot (Featherstone, one tape per substep): its gradients against central finite differences."""

import numpy as np
import pytest
import torch

from hexnewton.config import load_config
from hexnewton.errors import ConfigError


def _robot(num_envs: int, **settings):
    from hexnewton.sim.differentiable import DifferentiableCfg, DifferentiableHexapod

    return DifferentiableHexapod(load_config(["task=hexapod_flat"]).env, num_envs, cfg=DifferentiableCfg(**settings))


def test_the_gradient_of_a_rollout_in_the_air_matches_central_finite_differences():
    """Two control steps of 8 substeps (5 ms), 1 m above the ground: d(base position, a foot's height)/d(actions)."""
    from hexnewton.sim.differentiable import base_progress

    robot = _robot(2, substep=0.005, start_height=1.0)
    q0, qd0 = robot.initial_state()
    generator = torch.Generator().manual_seed(0)
    actions = (torch.rand(2, 2, 18, generator=generator) * 2 - 1) * 0.5

    def objective(a: torch.Tensor) -> torch.Tensor:
        q, qd, total = q0, qd0, 0.0
        for t in range(a.shape[0]):
            q_next, qd, body_q = robot.step(q, qd, a[t])
            total = total + base_progress(q, q_next) + 0.3 * q_next[:, 1] + 0.2 * body_q[:, 5, 2]
            q = q_next
        return total.sum()

    leaf = actions.clone().requires_grad_(True)
    objective(leaf).backward()
    assert torch.isfinite(leaf.grad).all() and leaf.grad.abs().max() > 0
    for _ in range(3):
        direction = torch.randn(actions.shape, generator=generator)
        direction /= direction.norm()
        eps = 1e-2
        with torch.no_grad():
            central = (objective(actions + eps * direction) - objective(actions - eps * direction)) / (2 * eps)
        np.testing.assert_allclose(float((leaf.grad * direction).sum()), float(central), rtol=0.02)


def test_a_substep_that_does_not_divide_the_control_step_is_refused():
    with pytest.raises(ConfigError, match="does not divide the control step 0.04 s into whole substeps"):
        _robot(1, substep=0.003)
