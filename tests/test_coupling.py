"""The leg-coupling matrix (hexnewton.evaluation.coupling): gradients through the differentiable robot."""

import json
from pathlib import Path

import numpy as np
import pytest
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


def test_the_architectures_are_compared_over_their_controllers_with_intervals(tmp_path):
    """Synthetic matrices: centralized controllers whose legs move only their own strokes, decentralized ones whose
    every leg moves every stroke alike: cross-leg shares near 0 and 5/6, a difference whose interval excludes 0."""
    from hexnewton.evaluation.coupling import by_architecture, plot

    rng = np.random.default_rng(0)
    records = []
    for k in range(3):
        own = np.hstack([np.eye(6) * (0.04 + 0.002 * k), np.full((6, 1), 0.01)]) + rng.uniform(0, 1e-4, (6, 7))
        alike = np.full((6, 7), 0.01 + 0.001 * k) + rng.uniform(0, 1e-4, (6, 7))
        for arch, matrix in (("centralized", own), ("decentralized", alike)):
            records.append({"controller": f"{arch}_s{k}/model.pt", "arch": arch, "closed_loop": matrix.tolist()})
            records[-1]["through_the_body"] = (matrix * 0.5).tolist()
    summary = by_architecture(records)
    share = summary["closed_loop_cross_leg_share"]
    assert share["centralized"]["controllers"] == 3 and share["centralized"]["mean"] < 0.01
    assert share["decentralized"]["mean"] == pytest.approx(5 / 6, abs=0.01)
    diff = share["decentralized_minus_centralized"]
    assert diff["low"] > 0.8 and diff["welch_p"] < 1e-3
    stroke = summary["through_the_body_own_stroke"]
    assert stroke["centralized"]["mean"] == pytest.approx(0.5 * 0.042, abs=1e-3)
    plot(records, tmp_path / "coupling.png")  # six controllers: one mean matrix per architecture and kind
    assert (tmp_path / "coupling.png").read_bytes()[:4] == b"\x89PNG"


def test_a_rerun_measures_only_the_controllers_not_measured_before(tmp_path, capsys):
    from hexnewton.evaluation.coupling import main

    controller = Path(__file__).resolve().parent.parent / "results/study/train/flat/centralized_s0/model_157.pt"
    small = [f"controllers={controller}", "states=1", "warmup=1", "every=1", "horizon=1", "device=cpu"]
    assert main([*small, f"out={tmp_path}"]) == 0
    first = json.loads((tmp_path / "coupling.json").read_text())
    assert main([*small, f"out={tmp_path}"]) == 0
    assert "measured before" in capsys.readouterr().out
    again = json.loads((tmp_path / "coupling.json").read_text())
    assert again["controllers"] == first["controllers"] and "closed_loop_cross_leg_share" in again["architectures"]
