"""The batched environment: physical invariants, the observation layout, rewards, resets, determinism."""

import numpy as np
import pytest
import torch
import warp as wp
from conftest import make_env, step_with_random_actions

from hexnewton.config import SolverCfg
from hexnewton.errors import ConfigError
from hexnewton.layout import ObservationLayout, leg_input_indices
from hexnewton.robot import LEG_NAMES, NEIGHBOUR_RING
from hexnewton.sim import kernels
from hexnewton.sim.env import HexapodEnv
from hexnewton.sim.kernels import REWARD_TERMS

LIMIT_TOL = 0.02  # [rad] soft MuJoCo limits may be exceeded by a little under load


def test_standing_in_position_mode(position_env):
    env = position_env
    env.reset()
    zero = torch.zeros(env.num_envs, env.num_actions)
    for _ in range(50):  # 2 s at 25 Hz
        obs, _, dones, _ = env.step(zero)
        base_z = env.body_poses()[:, 0, 2]
        assert torch.all(base_z > 0.1), "body sank"
        q = env.joint_positions()
        assert torch.all(q >= torch.as_tensor(env.joint_lower) - LIMIT_TOL)
        assert torch.all(q <= torch.as_tensor(env.joint_upper) + LIMIT_TOL)
        assert not dones.any()
    contacts = obs["policy"][:, env.layout.slices["foot_contacts"]]
    assert torch.all(contacts == 1.0)
    feet = env.foot_positions()
    assert np.all(feet[..., 2] - env._np_geometry["foot_radius"] > -0.005), "feet sank into the ground"
    assert torch.all(torch.isfinite(obs["policy"])) and torch.all(torch.isfinite(obs["privileged"]))


def test_zero_torque_sags_under_gravity(torque_env):
    env = torque_env
    env.reset()
    start = env.body_poses()[:, 0, 2].clone()
    zero = torch.zeros(env.num_envs, env.num_actions)
    for _ in range(50):
        _, _, dones, extras = env.step(zero)
        assert not dones.any() and not extras["time_outs"].any()
    # no actuator torque: the damped joints give way and the body sinks, but stays above the ground
    z = env.body_poses()[:, 0, 2]
    assert torch.all(z < start - 0.01)
    assert torch.all(z > float(env.geometry.body_half_extents[2]))


def test_conjugate_gradient_solver_stands_where_newtons_does():
    """env.solver.solver=cg: MuJoCo Warp's conjugate-gradient solver is the one built, and a robot holding its
    default pose in position mode for 2 s stands where Newton's solver holds it (same starts)."""
    import mujoco_warp

    heights = {}
    for solver in ("newton", "cg"):
        env = make_env(2, action_mode="position", solver=SolverCfg(solver=solver))
        want = mujoco_warp.SolverType.CG if solver == "cg" else mujoco_warp.SolverType.NEWTON
        assert int(env.solver.mjw_model.opt.solver) == int(want)
        zero = torch.zeros(env.num_envs, env.num_actions)
        for _ in range(50):
            _, _, dones, _ = env.step(zero)
            assert not dones.any()
        heights[solver] = env.body_poses()[:, 0, 2].clone()
    assert torch.all(heights["cg"] > 0.1), "body sank"
    assert torch.allclose(heights["cg"], heights["newton"], atol=2e-3), heights


def test_observation_layout_when_level_and_contacts(position_env):
    env = position_env
    env.reset()
    obs = env.get_observations()["policy"]
    sl = env.layout.slices
    assert torch.allclose(
        obs[:, sl["orientation"]], torch.tensor([1.0, 0, 0, 0, 1, 0]).expand(env.num_envs, 6), atol=1e-5
    )
    # lift robot 0 by 10 cm: its contacts go to 0, the others stay 1
    pose, _ = env.root_state()
    pose[0, 2] += 0.10
    env.refresh()
    contacts = env.get_observations()["policy"][:, sl["foot_contacts"]]
    assert torch.all(contacts[0] == 0.0)
    assert torch.all(contacts[1:] == 1.0)
    env.reset()


def test_segment_positions_frames():
    env_world = make_env(1, action_mode="position", segment_frame="world")
    pose, _ = env_world.root_state()
    pose[0, 0] += 1.5
    env_world.refresh()
    obs = env_world.get_observations()["policy"][0]
    sl = env_world.layout.slices["segment_positions"]
    world = obs[sl].view(6, 3, 3)
    bodies = env_world.body_poses()[0]
    seg = env_world._np_geometry["segment_body"]
    for leg in range(6):
        for s in range(3):
            assert torch.allclose(world[leg, s], bodies[seg[leg, s], :3], atol=1e-6)
    assert world[:, :, 0].mean() > 1.0  # world frame follows the robot


def test_last_action_slot_equals_action_sent(torque_env):
    env = torque_env
    env.reset()
    action = torch.linspace(-0.9, 0.9, env.num_actions).repeat(env.num_envs, 1)
    obs, _, dones, _ = env.step(action)
    got = obs["policy"][:, env.layout.slices["last_action"]]
    assert torch.allclose(got[~dones.bool()], action[~dones.bool()])
    # beyond the clip, the remembered action is the clipped one
    obs, _, dones, _ = env.step(3.0 * torch.ones(env.num_envs, env.num_actions))
    got = obs["policy"][:, env.layout.slices["last_action"]]
    assert torch.allclose(got[~dones.bool()], torch.ones_like(got[~dones.bool()]))


def test_each_leg_view_is_itself_and_its_neighbours():
    layout = ObservationLayout()
    views = leg_input_indices(layout, "local")
    for leg, view in zip(LEG_NAMES, views):
        assert len(view) == 42
        seen = set(LEG_NAMES) & {leg, *NEIGHBOUR_RING[leg]}
        expected = set()
        for other in seen:
            expected |= set(layout.leg_indices("segment_positions", other))
            expected |= set(layout.leg_indices("foot_contacts", other))
        for other in NEIGHBOUR_RING[leg]:
            expected |= set(layout.leg_indices("last_action", other))
        expected |= set(range(layout.slices["orientation"].start, layout.slices["orientation"].stop))
        assert set(view) == expected, leg


def test_reward_equals_forward_velocity():
    env = make_env(2, action_mode="position", terminate_on_body_contact=False)
    pose, vel = env.root_state()
    pose[:, 2] += 0.5  # in the air: nothing but gravity acts during one control step
    vel[0, 0] = 0.4
    vel[1, 0] = -0.2
    env.refresh()
    x0 = env.body_poses()[:, 0, 0].clone()
    _, reward, _, _ = env.step(torch.zeros(2, env.num_actions))
    x1 = env.body_poses()[:, 0, 0]
    assert torch.allclose(reward, torch.tensor([0.4, -0.2]), atol=1e-3)
    assert torch.allclose(reward, env.base_velocity()[:, 0], atol=1e-6)
    assert torch.allclose((x1 - x0) / env.control_dt, reward, atol=1e-3)


def test_extra_reward_terms_are_weighted_and_summed():
    env = make_env(2, action_mode="position", rewards={"forward_velocity": 1.0, "alive": 0.25})
    _, reward, _, _ = env.step(torch.zeros(2, env.num_actions))
    assert torch.allclose(reward, env.base_velocity()[:, 0] + 0.25, atol=1e-6)
    with pytest.raises(ConfigError, match="unknown reward terms"):
        make_env(1, rewards={"speed": 1.0})
    assert "forward_velocity" in REWARD_TERMS


def test_time_out_resets_only_that_env():
    a = make_env(3, action_mode="position", seed=5)
    b = make_env(3, action_mode="position", seed=5)
    b.episode_length_buf[0] = b.max_episode_length - 1
    zero = torch.zeros(3, a.num_actions)
    _, _, done_a, extras_a = a.step(zero)
    _, _, done_b, extras_b = b.step(zero)
    assert done_b.tolist() == [1, 0, 0] and extras_b["time_outs"].tolist() == [1, 0, 0]
    assert not done_a.any()
    assert b.episode_length_buf.tolist() == [0, 1, 1]
    assert torch.equal(a.body_poses()[1:], b.body_poses()[1:])
    assert torch.equal(a.get_observations()["policy"][1:], b.get_observations()["policy"][1:])


def test_termination_resets_only_that_env():
    env = make_env(3, action_mode="position")
    pose, _ = env.root_state()
    pose[1, 3:7] = torch.tensor([1.0, 0.0, 0.0, 0.0])  # upside down: a flip
    pose[1, 2] += 0.3
    env.refresh()
    _, _, dones, extras = env.step(torch.zeros(3, env.num_actions))
    assert dones.tolist() == [0, 1, 0] and not extras["time_outs"].any()
    assert env.final_episode_buf[1, 3].item() == 3.0  # flip
    assert env.final_episode_buf[1, 4].item() == kernels.FALL_FLIPPED  # the fall record: a flip
    assert env.fell_buf.tolist() == [0, 0, 0]  # cleared by the reset
    # the reset env is standing level again at the spawn height
    assert abs(env.body_poses()[1, 0, 2].item() - (env.stand_height + 0.005)) < 1e-4
    assert torch.allclose(
        env.get_observations()["policy"][1, env.layout.slices["orientation"]], torch.tensor([1.0, 0, 0, 0, 1, 0])
    )


@wp.kernel
def _self_collision_probe(body_q: wp.array[wp.transform], geo: kernels.RobotGeometry, out: wp.array[int]):
    env = wp.tid()
    out[env] = int(kernels.self_collision(body_q, geo, env * geo.bodies_per_world))


def _collides(env, joint_values: dict[int, float]) -> bool:
    env.reset()
    joint_q = wp.to_torch(env.state_0.joint_q).view(env.num_envs, -1)
    coords = torch.as_tensor(env.geometry.joint_coord.numpy()).long()
    for joint, value in joint_values.items():
        joint_q[0, coords[joint]] = value
    env.refresh()
    out = wp.zeros(env.num_envs, dtype=int)
    wp.launch(_self_collision_probe, dim=env.num_envs, inputs=[env.state_0.body_q, env.geometry, out])
    return bool(out.numpy()[0])


def test_self_collision_detector(position_env):
    env = position_env
    assert not _collides(env, {})
    # lf swung 75 deg back and lm 75 deg forward (beyond the limits): the two legs cross
    assert _collides(env, {0: 1.3, 3: -1.3})
    # lf tibia folded under the body (beyond its limit): foot inside the body box
    assert _collides(env, {1: 0.0, 2: -1.6})
    # the joint limits keep legs clear: the most-crossed in-limit pose does not collide
    assert not _collides(env, {0: 0.5236, 3: -0.5236})
    assert not _collides(env, {1: 1.2, 2: -0.9})
    env.reset()


def test_same_seed_same_rollout():
    def rollout(seed):
        env = make_env(3, seed=seed, init_joint_noise=0.1)
        gen = torch.Generator().manual_seed(1)
        out = []
        for _ in range(10):
            obs, rew, _, _ = env.step(torch.rand(3, env.num_actions, generator=gen) * 2 - 1)
            out.append(torch.cat([obs["policy"], rew[:, None]], 1))
        return torch.stack(out)

    first, second, other = rollout(7), rollout(7), rollout(8)
    assert torch.equal(first, second)
    assert not torch.equal(first, other)


def test_bad_env_arguments():
    from hexnewton.config import EnvCfg

    with pytest.raises(ConfigError, match="action_mode"):
        make_env(1, action_mode="velocity")
    with pytest.raises(ConfigError, match="positive"):
        HexapodEnv(EnvCfg(), 0)
    with pytest.raises(ConfigError, match="positive"):
        HexapodEnv(EnvCfg(), -4)
    with pytest.raises(ConfigError, match="does not exist"):
        make_env(1, urdf="/nonexistent/robot.urdf")


@pytest.mark.parametrize("terrain", [None, "rough_010"])
def test_captured_cpu_step_matches_eager_stepping_bit_for_bit(terrain):
    """On the CPU the control step is recorded once and replayed (Warp's APIC capture): the same numbers as eager,
    on the plane (MuJoCo Warp's contacts) and on a height field (Newton's collision pipeline inside the recording)."""

    def env(capture):
        return make_env(
            8,
            seed=3,
            terrain=terrain,
            solver=SolverCfg(use_cuda_graph=capture),
            init_joint_noise=0.05,
            episode_length=15,
        )

    captured, eager = env(True), env(False)
    assert captured.contact_pipeline == ("mujoco" if terrain is None else "newton")
    assert captured.graph is not None and eager.graph is None
    generator = torch.Generator().manual_seed(0)
    ended = 0
    for _ in range(40):  # episodes of 15 steps: they end and reset inside the recording
        actions = torch.rand(8, 18, generator=generator) * 2 - 1
        obs_c, rew_c, done_c, extras_c = captured.step(actions)
        obs_e, rew_e, done_e, extras_e = eager.step(actions)
        assert torch.equal(obs_c["policy"], obs_e["policy"]) and torch.equal(rew_c, rew_e)
        assert torch.equal(done_c, done_e) and torch.equal(extras_c["time_outs"], extras_e["time_outs"])
        ended += int(done_c.sum())
    assert ended >= 8


def test_contact_capacity_flat_default_holds_and_overflow_warns(capsys):
    """Flat ground keeps 38 contact candidates per world every step: the default capacity holds them under random
    torques; a capacity below that drops contacts, which the env reports once instead of hiding."""
    generator = torch.Generator().manual_seed(0)
    for nconmax, overflows in ((None, False), (16, True)):
        env = make_env(num_envs=8, action_mode="torque", solver=SolverCfg(nconmax=nconmax))
        env.reset()
        step_with_random_actions(env, 20, generator)
        assert env.contacts_overflowed() == overflows
        assert env.warn_if_overflowed() == overflows
        env.warn_if_overflowed()
        warnings = capsys.readouterr().out.count("ran out of contact or constraint capacity")
        assert warnings == (1 if overflows else 0)


def test_newton_contacts_beyond_capacity_are_reported():
    """On a height field Newton's collision pipeline finds the contacts; more than it holds is reported too."""
    generator = torch.Generator().manual_seed(0)
    for nconmax, overflows in ((None, False), (2, True)):
        env = make_env(num_envs=4, terrain="rough_010", action_mode="position", solver=SolverCfg(nconmax=nconmax))
        assert env.contact_pipeline == "newton"
        step_with_random_actions(env, 10, generator)
        assert env.contacts_overflowed() == overflows


@pytest.mark.slow
def test_a_lone_world_gets_a_contact_pool_of_its_own():
    """Many worlds share one contact pool; a single world (play.py) gets MIN_CONTACT_POOL by default, which holds its
    peak under random targets on the roughest map (41 contacts, on the CPU), where 40 of its own overflow."""
    from hexnewton.sim.scene import MIN_CONTACT_POOL

    for nconmax, overflows in ((None, False), (40, True)):
        env = make_env(
            num_envs=1,
            terrain="rough_015",
            action_mode="position",
            solver=SolverCfg(nconmax=nconmax, leg_contacts="newton"),
        )
        assert env.solver.mjw_data.naconmax == (nconmax or MIN_CONTACT_POOL)
        step_with_random_actions(env, 200, torch.Generator().manual_seed(0))
        assert env.contacts_overflowed() == overflows


def test_height_field_cells_tested_per_world_stay_within_the_budget():
    """NEWTON_TRIANGLE_PAIRS_PER_WORLD sizes the pipeline's triangle-pair buffer for thousands of worlds, and a sorted
    pipeline keeps SORTED_CONTACTS_MIN_TRIANGLE_PAIRS_PER_WORLD at least; the cells tested per world under violent
    motion on the roughest evaluation map stay below the smaller budget (so below half the larger)."""
    from hexnewton.sim.scene import (
        NEWTON_MIN_TRIANGLE_PAIRS,
        NEWTON_TRIANGLE_PAIRS_PER_WORLD,
        SORTED_CONTACTS_MIN_TRIANGLE_PAIRS_PER_WORLD,
    )

    env = make_env(num_envs=16, terrain="rough_015", action_mode="position", solver=SolverCfg(leg_contacts="newton"))
    narrow = env.collision_pipeline.narrow_phase
    assert narrow.max_triangle_pairs == max(NEWTON_TRIANGLE_PAIRS_PER_WORLD * env.num_envs, NEWTON_MIN_TRIANGLE_PAIRS)
    generator = torch.Generator().manual_seed(1)
    peak = 0
    for _ in range(60):
        env.step(torch.rand(env.num_envs, env.num_actions, generator=generator) * 2 - 1)
        peak = max(peak, int(narrow.triangle_pairs_count.numpy()[0]))
    assert 0 < peak / env.num_envs < SORTED_CONTACTS_MIN_TRIANGLE_PAIRS_PER_WORLD <= NEWTON_TRIANGLE_PAIRS_PER_WORLD / 2
    assert not env.contacts_overflowed()


def test_height_field_cells_beyond_the_buffer_are_reported(monkeypatch, capsys):
    """A triangle-pair buffer too small for the height-field cells under the feet drops contacts; the env records
    it and says so once, naming the buffer (Newton itself only prints a line from a kernel)."""
    import hexnewton.sim.scene as scene_module

    monkeypatch.setattr(scene_module, "NEWTON_MIN_TRIANGLE_PAIRS", 0)
    monkeypatch.setattr(scene_module, "NEWTON_TRIANGLE_PAIRS_PER_WORLD", 2)
    env = make_env(num_envs=4, terrain="rough_015", action_mode="position", solver=SolverCfg(leg_contacts="newton"))
    assert env.collision_pipeline.narrow_phase.max_triangle_pairs == 8
    step_with_random_actions(env, 5, torch.Generator().manual_seed(0))
    assert env.contacts_overflowed()
    assert env.warn_if_overflowed()
    env.warn_if_overflowed()
    out = capsys.readouterr().out
    assert out.count("tested more height-field cells than its buffer holds (8 triangle pairs for 4 worlds)") == 1
    assert "ran out of contact or constraint capacity" not in out
