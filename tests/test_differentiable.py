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
            q_next, qd, body_q, _ = robot.step(q, qd, a[t])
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


def test_the_actor_observes_the_differentiable_robot_as_the_environment_observes_its_own():
    """At the reset pose both robots give the same actor observation, by the same kernel (segment positions in the
    body frame, foot contacts, orientation, last action)."""
    from hexnewton.sim.env import HexapodEnv

    cfg = load_config(["task=hexapod_flat", "env.init_joint_noise=0", "num_envs=2"])
    env = HexapodEnv(cfg.env, 2, device="cpu", seed=0)
    robot = _robot(2, start_height=None)
    q, _ = robot.initial_state()
    observed = robot.observe(robot.body_poses(q), torch.zeros(2, 18))
    expected = env.get_observations()["policy"]
    assert observed.shape == expected.shape
    torch.testing.assert_close(observed, expected, atol=1e-6, rtol=0)
    contacts = robot.layout.slices["foot_contacts"]
    assert (observed[:, contacts] == 1).all()  # standing: every foot on the ground


def test_the_gradient_through_ground_contact_of_one_substep_matches_finite_differences_in_the_joint_angles():
    """One 5 ms substep with the robot's feet pressing into the ground: d(joint rates)/d(joint angles). The
    contact forces' torque arms move with the joint angles; Featherstone's own tape got these wrong (it re-reads
    the wrenches it overwrote), which DifferentiableHexapod's backward pass repairs."""
    cfg = load_config(["task=hexapod_flat", "env.decimation=1"]).env
    from hexnewton.sim.differentiable import DifferentiableCfg, DifferentiableHexapod

    robot = DifferentiableHexapod(cfg, 1, cfg=DifferentiableCfg(substep=0.005, start_height=0.135))
    q0, qd0 = robot.initial_state()
    generator = torch.Generator().manual_seed(0)
    actions = (torch.rand(1, 18, generator=generator) * 2 - 1) * 0.5
    weights = torch.randn(qd0.shape, generator=generator)

    def objective(q: torch.Tensor) -> torch.Tensor:
        return (robot.step(q, qd0, actions)[1] * weights).sum()

    leaf = q0.clone().requires_grad_(True)
    objective(leaf).backward()
    assert robot.contacts.rigid_contact_count.numpy()[0] > 0
    for _ in range(3):
        direction = torch.zeros(q0.shape)
        direction[:, 7:] = torch.randn(1, 18, generator=generator)  # the joint angles only
        eps = 1e-3
        with torch.no_grad():
            central = (objective(q0 + eps * direction) - objective(q0 - eps * direction)) / (2 * eps)
        np.testing.assert_allclose(float((leaf.grad * direction).sum()), float(central), rtol=0.02)


def test_a_policys_parameters_receive_the_gradient_of_its_progress_through_a_touchdown():
    """A small torch policy drives two robots dropped 3 cm onto the ground for two control steps (80 ms; the feet
    land in the second): d(forward progress)/d(policy parameters) against central finite differences, along random
    directions in parameter space, with the default soft contact (damping and friction)."""
    from hexnewton.sim.differentiable import rollout_progress

    robot = _robot(2, substep=0.001, start_height=0.17)
    torch.manual_seed(0)
    policy = torch.nn.Sequential(
        torch.nn.Linear(robot.layout.dim, 16), torch.nn.Tanh(), torch.nn.Linear(16, 18), torch.nn.Tanh()
    )
    q0, qd0 = robot.initial_state()
    params = list(policy.parameters())

    def objective() -> torch.Tensor:
        return rollout_progress(robot, policy, q0, qd0, 2)[0].sum()

    objective().backward()
    grads = [p.grad.clone() for p in params]
    assert robot.contacts.rigid_contact_count.numpy()[0] > 0
    generator = torch.Generator().manual_seed(3)
    for _ in range(3):
        directions = [torch.randn(p.shape, generator=generator) for p in params]
        norm = torch.sqrt(sum((d * d).sum() for d in directions))
        directions = [d / norm for d in directions]
        eps = 0.02
        with torch.no_grad():
            for p, d in zip(params, directions):
                p += eps * d
            plus = float(objective())
            for p, d in zip(params, directions):
                p -= 2 * eps * d
            minus = float(objective())
            for p, d in zip(params, directions):
                p += eps * d
        analytic = float(sum((g * d).sum() for g, d in zip(grads, directions)))
        np.testing.assert_allclose(analytic, (plus - minus) / (2 * eps), rtol=0.02)


def test_the_differentiable_robot_rewards_a_step_as_the_environment_does_and_its_gradient_matches_finite_differences():
    """Every reward term weighted: after two control steps of the MuJoCo Warp environment, the differentiable robot's
    reward of the environment's own body poses, twists and actions equals the environment's (one reward kernel
    function for both); and its gradient in the twists and actions matches central finite differences."""
    from hexnewton.sim.env import HexapodEnv

    weights = {"lateral_velocity": 0.5, "action_rate": 0.1, "torque": 0.2, "upright": 0.3, "alive": 0.05}
    terms = [f"env.rewards.{name}={w}" for name, w in weights.items()]
    cfg = load_config(["task=hexapod_flat", "env.init_joint_noise=0", "num_envs=2", *terms])
    env = HexapodEnv(cfg.env, 2, device="cpu", seed=0)
    generator = torch.Generator().manual_seed(1)
    first, second = ((torch.rand(2, 18, generator=generator) * 2 - 1) * 0.8 for _ in range(2))
    env.step(first)
    _, reward, done, _ = env.step(second)
    assert not done.any()
    from hexnewton.sim.differentiable import DifferentiableHexapod

    robot = DifferentiableHexapod(cfg.env, 2)
    body_q = torch.as_tensor(env.state_0.body_q.numpy()).view(2, -1, 7)
    body_qd = torch.as_tensor(env.state_0.body_qd.numpy()).view(2, -1, 6)
    torch.testing.assert_close(robot.reward(body_q, body_qd, second, first), reward, atol=1e-5, rtol=1e-5)
    inputs = [body_qd.clone().requires_grad_(True), second.clone().requires_grad_(True)]
    robot.reward(body_q, inputs[0], inputs[1], first).sum().backward()
    for _ in range(3):
        directions = [torch.randn(x.shape, generator=generator) for x in inputs]
        eps = 1e-3
        with torch.no_grad():
            plus = robot.reward(body_q, *(x + eps * d for x, d in zip(inputs, directions)), first).sum()
            minus = robot.reward(body_q, *(x - eps * d for x, d in zip(inputs, directions)), first).sum()
        analytic = sum(float((x.grad * d).sum()) for x, d in zip(inputs, directions))
        np.testing.assert_allclose(analytic, float(plus - minus) / (2 * eps), rtol=0.02)


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=pytest.mark.gpu)])
def test_recorded_control_steps_give_the_states_and_gradients_of_launching_each_kernel(device):
    """Three control steps on the ground under random torques, each step's forward and backward pass replayed from
    one recording (after its first run) or launched kernel by kernel: the same states and the same gradients."""
    from hexnewton.sim.differentiable import DifferentiableCfg, DifferentiableHexapod

    env_cfg = load_config(["task=hexapod_flat"]).env
    results = {}
    for use_graph in (True, False):
        cfg = DifferentiableCfg(substep=0.001, use_graph=use_graph)
        sim = DifferentiableHexapod(env_cfg, 3, device=device, cfg=cfg)
        q0, qd0 = sim.initial_state()
        torch.manual_seed(1)
        actions = (0.3 * torch.randn(3, 3, 18, device=q0.device)).requires_grad_(True)
        q, qd = q0, qd0
        for k in range(3):
            q, qd, body_q, _ = sim.step(q, qd, actions[k])
        loss = (q[:, 0] + 0.3 * q[:, 2] + body_q[:, 1:, 2].sum(dim=1)).sum() + 0.01 * qd.square().sum()
        loss.backward()
        results[use_graph] = (q.detach(), actions.grad.clone())
        assert set(sim.graphs) == ({"forward_keep", "backward"} if use_graph else set()), "replays from recordings"
        assert sim.passes_run == {"forward": 0, "forward_keep": 3, "backward": 3}
    (q_rec, g_rec), (q_each, g_each) = results[True], results[False]
    assert torch.isfinite(q_each).all() and torch.isfinite(g_each).all() and g_each.abs().max() > 1e-3
    torch.testing.assert_close(q_rec, q_each, rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(g_rec, g_each, rtol=1e-4, atol=1e-6 * float(g_each.abs().max()))


def _steps_and_gradients(sim, steps: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``steps`` control steps of ``sim`` (2 envs) on the ground under random torques: the last joint coordinates and
    the actions' gradient of a loss of the positions, the bodies' heights and the rates."""
    q, qd = sim.initial_state()
    torch.manual_seed(seed)
    actions = (0.3 * torch.randn(steps, 2, 18)).requires_grad_(True)
    for k in range(steps):
        q, qd, body_q, _ = sim.step(q, qd, actions[k])
    (q[:, 0] + 0.3 * q[:, 2] + body_q[:, 1:, 2].sum(dim=1) + 0.01 * qd.square().sum(dim=1)).sum().backward()
    return q.detach(), actions.grad.clone()


def test_the_tile_inertia_gives_the_states_and_gradients_of_the_dense_one():
    """Featherstone's joint-space inertia and its factor by Warp's tile operations (the default) or by its dense
    per-robot loops: two control steps on the ground under random torques, the same states and gradients."""
    from hexnewton.sim.differentiable import DifferentiableCfg, DifferentiableHexapod

    env_cfg = load_config(["task=hexapod_flat"]).env
    results = {}
    for tile in (True, False):
        sim = DifferentiableHexapod(env_cfg, 2, cfg=DifferentiableCfg(substep=0.001, tile_gemm=tile))
        results[tile] = _steps_and_gradients(sim, 2, seed=2)
    (q_tile, g_tile), (q_dense, g_dense) = results[True], results[False]
    assert torch.isfinite(g_dense).all() and g_dense.abs().max() > 1e-3
    torch.testing.assert_close(q_tile, q_dense, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(g_tile, g_dense, rtol=1e-3, atol=1e-4 * float(g_dense.abs().max()))


def test_kept_substep_states_give_the_gradients_of_recomputing_the_substeps():
    """The backward pass tapes each substep from the starting state its forward pass kept, or from the control step's
    substeps recomputed: three control steps on the ground under random torques, the same gradients; and a rollout
    without gradients keeps nothing."""
    from hexnewton.sim.differentiable import DifferentiableCfg, DifferentiableHexapod

    env_cfg = load_config(["task=hexapod_flat"]).env
    results = {}
    for keep in (True, False):
        sim = DifferentiableHexapod(env_cfg, 2, cfg=DifferentiableCfg(substep=0.001, keep_substep_states=keep))
        results[keep] = _steps_and_gradients(sim, 3, seed=3)
        assert sim.passes_run["forward_keep"] == (3 if keep else 0)
        q, qd = sim.initial_state()
        with torch.no_grad():
            sim.step(q, qd, torch.zeros(2, 18))
        assert sim.passes_run["forward"] == (1 if keep else 4), "a step without gradients keeps no states"
    (q_kept, g_kept), (q_again, g_again) = results[True], results[False]
    assert torch.isfinite(g_again).all() and g_again.abs().max() > 1e-3
    torch.testing.assert_close(q_kept, q_again, rtol=0, atol=0)
    torch.testing.assert_close(g_kept, g_again, rtol=1e-5, atol=1e-6 * float(g_again.abs().max()))
