"""The leg-coupling matrix (hexnewton.evaluation.coupling): gradients through the differentiable robot."""

import numpy as np
import torch

from hexnewton.config import load_config


def _standing_robot():
    from hexnewton.sim.differentiable import DifferentiableCfg, DifferentiableHexapod

    robot = DifferentiableHexapod(load_config(["task=hexapod_flat"]).env, 1, cfg=DifferentiableCfg(substep=0.001))
    return robot, *robot.initial_state()


def test_through_the_body_each_legs_actions_move_its_own_stroke_most():
    """One control step from standing: a leg's own torques move its foot directly, the others only through the
    body, so each row's diagonal entry outweighs the other legs' together; the body's progress responds too."""
    from hexnewton.evaluation.coupling import coupling_matrix, cross_leg_share

    robot, q, qd = _standing_robot()
    matrix = coupling_matrix(robot, lambda obs: torch.zeros(1, 18), q, qd, 1, closed_loop=False)
    assert 0 <= cross_leg_share(matrix) < 0.5
    assert matrix.shape == (6, 7) and np.isfinite(matrix).all() and (matrix >= 0).all()
    legs = matrix[:, :6]
    assert (legs.argmax(axis=1) == np.arange(6)).all(), legs
    assert (np.diag(legs) > legs.sum(axis=1) - np.diag(legs)).all()  # more than all the others together
    assert matrix[:, 6].max() > 0


def test_the_closed_loop_adds_the_controllers_answer_and_only_that():
    """A controller that ignores what it observes answers nothing: its closed-loop matrix is the one through the
    body. One that acts on its observation spreads a disturbance to the other legs: the two matrices differ."""
    from hexnewton.evaluation.coupling import coupling_matrix

    robot, q, qd = _standing_robot()
    blind = lambda obs: 0.0 * obs[:, :18] + 0.2  # noqa: E731
    closed = coupling_matrix(robot, blind, q, qd, 2, closed_loop=True)
    body = coupling_matrix(robot, blind, q, qd, 2, closed_loop=False)
    np.testing.assert_allclose(closed, body, rtol=1e-6, atol=1e-9)

    torch.manual_seed(0)
    layer = torch.nn.Linear(robot.layout.dim, 18)
    seeing = lambda obs: torch.tanh(layer(obs))  # noqa: E731
    closed = coupling_matrix(robot, seeing, q, qd, 2, closed_loop=True)
    body = coupling_matrix(robot, seeing, q, qd, 2, closed_loop=False)
    assert np.abs(closed - body).max() > 0.05 * body.max()
