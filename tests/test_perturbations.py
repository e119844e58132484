"""Perturbations (env.perturb): a failed leg (limp or locked), weak legs, a delayed action, the body mass, the contact
friction, pushes and observation noise; and their bad values."""

from pathlib import Path

import numpy as np
import pytest
import torch

from hexnewton.config import load_config
from hexnewton.errors import ConfigError


def _env(*overrides, num_envs=2):
    from hexnewton.sim.env import HexapodEnv

    cfg = load_config(["task=hexapod_flat", *overrides])
    return HexapodEnv(cfg.env, num_envs, device="cpu", seed=0)


def _torques(env) -> np.ndarray:
    """(num_envs, 6 legs, 3 joints) the torques [N·m] the last step commanded, in action order."""
    dof = env.geometry.joint_dof.numpy()
    return env.control.joint_f.numpy().reshape(env.num_envs, -1)[:, dof].reshape(env.num_envs, 6, 3)


def test_a_failed_leg_gets_no_torque_from_its_time_on_and_weak_legs_a_share():
    env = _env(
        "env.perturb.failed_leg=4",
        "env.perturb.failed_leg_after=0.05",  # two control steps of 25 ms
        "env.perturb.leg_torque_scale=[0.25,1,1,1,1,1]",
    )
    action = 0.2
    full = action * env.cfg.torque_limit * np.array(env.geometry.command_sign.numpy()).reshape(6, 3)
    strength = np.array([0.25, 1, 1, 1, 1, 1])
    for step in range(4):
        _, _, done, _ = env.step(torch.full((2, 18), action))
        assert not done.any()
        strength[4] = 0.0 if step >= 2 else 1.0
        np.testing.assert_allclose(_torques(env), np.broadcast_to(strength[:, None] * full, (2, 6, 3)), rtol=1e-6)
    env.reset()
    env.step(torch.full((2, 18), action))
    np.testing.assert_allclose(_torques(env)[:, 4], np.broadcast_to(full[4], (2, 3)), rtol=1e-6)  # a new episode


@pytest.mark.parametrize("delay", [1, 2])
def test_a_delayed_action_commands_the_torque_of_the_action_so_many_steps_before(delay):
    env = _env(f"env.perturb.action_delay={delay}")
    generator = torch.Generator().manual_seed(delay)
    actions = [(torch.rand(2, 18, generator=generator) * 2 - 1) * 0.3 for _ in range(6)]
    signs = np.array(env.geometry.command_sign.numpy()).reshape(6, 3)
    for step, action in enumerate(actions):
        env.step(action)
        expected = np.zeros((2, 6, 3)) if step < delay else actions[step - delay].numpy().reshape(2, 6, 3)
        np.testing.assert_allclose(_torques(env), expected * signs * env.cfg.torque_limit, rtol=1e-5, atol=1e-6)
        # the observation's last action is the one the policy sent, not the one applied
        np.testing.assert_allclose(env.last_action.numpy(), action.numpy(), rtol=1e-6)
    env.reset()
    env.step(actions[0])
    assert np.abs(_torques(env)).max() == 0.0, "a new episode has no earlier action to apply"


@pytest.mark.parametrize(
    "override, message",
    [
        ("env.perturb.failed_leg=6", "env.perturb.failed_leg must be a leg index 0-5 or -1"),
        ("env.perturb.failed_leg_after=-1", "env.perturb.failed_leg_after must be >= 0 s"),
        ("env.perturb.leg_torque_scale=[1,1,1]", "env.perturb.leg_torque_scale must be 6 factors in \\[0, 2\\]"),
        ("env.perturb.leg_torque_scale=[1,1,1,1,1,-0.5]", "6 factors in \\[0, 2\\], one per leg"),
        ("env.perturb.action_delay=3", "env.perturb.action_delay must be 0-2 control steps"),
        ("env.perturb.push_impulse=-1", "env.perturb.push_impulse must be >= 0 N·s and env.perturb.push_interval > 0"),
        ("env.perturb.push_interval=0", "env.perturb.push_interval > 0 s, got 0.0 and 0.0"),
        ("env.perturb.failed_leg_mode=stuck", "unknown env.perturb.failed_leg_mode 'stuck'; accepted: limp, locked"),
        ("env.perturb.friction=[-0.1,1]", "env.perturb.friction must be \\[low, high\\] friction coefficients"),
        ("env.perturb.friction=[1.5,0.2]", "0.01 <= low <= high <= 20.0"),
        ("env.perturb.body_mass_scale=[2]", "env.perturb.body_mass_scale must be \\[low, high\\] mass factors"),
    ],
)
def test_perturbations_out_of_range_are_refused_with_what_is_accepted(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(["task=hexapod_flat", override])


def test_perturbations_need_torque_actions():
    with pytest.raises(ConfigError, match="act on torques: they need env.action_mode=torque"):
        load_config(["task=hexapod_flat", "env.action_mode=position", "env.perturb.failed_leg=0"])


def test_a_checkpoint_trained_without_perturbations_is_evaluated_with_them():
    from hexnewton.evaluation.episodes import config_from_checkpoint

    checkpoint = Path(__file__).resolve().parents[1] / "results/study/train/flat/decentralized_s0/model_157.pt"
    cfg = config_from_checkpoint(checkpoint, {"env.perturb.failed_leg": 1, "env.perturb.action_delay": 1})
    assert (cfg.env.perturb.failed_leg, cfg.env.perturb.action_delay) == (1, 1)
    from hexnewton.sim.env import HexapodEnv

    wrong = config_from_checkpoint(checkpoint, {"env.perturb.failed_leg": 9})
    with pytest.raises(ConfigError, match="env.perturb.failed_leg must be a leg index"):
        HexapodEnv(wrong.env, 1, device="cpu")


def test_observation_noise_has_its_std_on_its_term_alone_and_is_the_same_for_groups_of_one_seed():
    from hexnewton.sim.env import HexapodEnv

    cfg = load_config(["task=hexapod_flat", "env.perturb.obs_noise={segment_positions: 0.01}"])
    quiet_cfg = load_config(["task=hexapod_flat"])
    noisy = HexapodEnv(cfg.env, 64, device="cpu", seed=[5, 5], group_size=32)
    quiet = HexapodEnv(quiet_cfg.env, 64, device="cpu", seed=[5, 5], group_size=32)
    diff = (noisy.get_observations()["policy"] - quiet.get_observations()["policy"]).numpy()
    segments = noisy.layout.slices["segment_positions"]
    assert np.std(diff[:, segments]) == pytest.approx(0.01, rel=0.05) and abs(np.mean(diff[:, segments])) < 1e-3
    others = np.ones(diff.shape[1], dtype=bool)
    others[segments] = False
    assert np.all(diff[:, others] == 0.0)
    np.testing.assert_array_equal(diff[:32], diff[32:])  # two groups of one seed: the same noise
    assert np.abs(diff[0] - diff[1]).max() > 0, "each env of a group its own"
    noisy.step(torch.zeros(64, 18))
    quiet.step(torch.zeros(64, 18))
    again = (noisy.get_observations()["policy"] - quiet.get_observations()["policy"]).numpy()
    assert np.abs(again[:, segments] - diff[:, segments]).max() > 0, "new noise every step"


def test_observation_noise_of_an_unknown_term_is_refused():
    with pytest.raises(ConfigError, match="unknown observation term 'joint_angles'; accepted: segment_positions"):
        load_config(["task=hexapod_flat", "env.perturb.obs_noise={joint_angles: 0.1}"])
    with pytest.raises(ConfigError, match="env.perturb.obs_noise.orientation must be a standard deviation >= 0"):
        load_config(["task=hexapod_flat", "env.perturb.obs_noise={orientation: -0.1}"])


def test_a_push_changes_the_robots_momentum_by_its_impulse_horizontally_at_its_interval():
    """In the air (nothing but gravity), the robot's momentum changes by m g dt downwards every control step and by
    the push's 2 N·s horizontally every second step (push_interval 0.1 s at 40 ms steps), at a random phase and
    direction per env; two groups of one seed are pushed alike."""
    from hexnewton.sim.env import HexapodEnv

    cfg = load_config(["task=hexapod_flat", "env.perturb.push_impulse=2.0", "env.perturb.push_interval=0.1"])
    env = HexapodEnv(cfg.env, 4, device="cpu", seed=[1, 1], group_size=2)
    masses = env.model.body_mass.numpy().reshape(4, -1)
    pose, _ = env.root_state()
    pose[:, 2] += 1.0
    env.refresh()

    def momentum():
        return (masses[..., None] * env.state_0.body_qd.numpy().reshape(4, -1, 6)[..., :3]).sum(1)

    pushed = []
    for _ in range(6):
        before = momentum()
        env.step(torch.zeros(4, 18))
        change = momentum() - before
        np.testing.assert_allclose(change[:, 2], -masses.sum(1) * 9.81 * env.control_dt, rtol=1e-3)
        horizontal = np.linalg.norm(change[:, :2], axis=1)
        assert np.all((np.abs(horizontal - 2.0) < 1e-3) | (horizontal < 1e-3)), horizontal
        pushed.append(horizontal > 1.0)
        np.testing.assert_allclose(change[:2], change[2:], atol=1e-6)  # the second group is pushed as the first
    pushed = np.array(pushed)
    assert np.all(pushed.sum(0) == 3), "every second step"
    assert not np.array_equal(pushed[:, 0], pushed[:, 1]), "each env at its own phase"


def test_a_locked_leg_keeps_its_joint_angles_from_its_failure_on_and_is_free_again_in_a_new_episode():
    env = _env(
        "env.perturb.failed_leg=0",
        "env.perturb.failed_leg_mode=locked",
        "env.perturb.failed_leg_after=0.2",  # five control steps of 40 ms
        "env.terminate_on_body_contact=false",
        "env.terminate_on_flip=false",
        "env.terminate_on_self_collision=false",
        num_envs=1,
    )
    leg0, leg1 = env.joint_coords[:3], env.joint_coords[3:6]

    def angles(coords):
        return env.state_0.joint_q.numpy()[coords].copy()

    for _ in range(5):  # the leg is driven (and so moves) until it fails
        env.step(torch.full((1, 18), 0.5))
    at_failure, others = angles(leg0), angles(leg1)
    for _ in range(8):  # then the opposite command moves the other legs, not the locked one
        env.step(torch.full((1, 18), -0.5))
    assert np.abs(angles(leg0) - at_failure).max() < 0.01, "a locked joint moves by less than 10 mrad"
    assert np.abs(angles(leg1) - others).max() > 0.2
    env.reset()
    free = angles(leg0)
    for _ in range(3):
        env.step(torch.full((1, 18), 0.5))
    assert np.abs(angles(leg0) - free).max() > 0.1, "before its failure time the leg moves again"


def test_a_limp_leg_sags_where_a_locked_one_holds():
    sag = {}
    for mode in ("limp", "locked"):
        env = _env("env.perturb.failed_leg=1", f"env.perturb.failed_leg_mode={mode}", num_envs=1)
        start = env.state_0.joint_q.numpy()[env.joint_coords[3:6]].copy()
        for _ in range(6):
            env.step(torch.zeros(1, 18))
        sag[mode] = np.abs(env.state_0.joint_q.numpy()[env.joint_coords[3:6]] - start).max()
    assert sag["locked"] < 0.01 < sag["limp"]


def test_every_contact_of_a_robot_has_its_envs_drawn_friction():
    from hexnewton.sim.env import HexapodEnv

    cfg = load_config(["task=hexapod_flat", "env.perturb.friction=[0.2,1.5]"])
    env = HexapodEnv(cfg.env, 4, device="cpu", seed=[0, 1, 2, 0], group_size=1)
    assert np.all((env.friction >= 0.2) & (env.friction <= 1.5))
    assert env.friction[0] == env.friction[3] != env.friction[1], "groups of one seed draw alike, others not"
    for _ in range(3):
        env.step(torch.zeros(4, 18))
    data = env.solver.mjw_data
    count = int(data.nacon.numpy()[0])
    friction, world = data.contact.friction.numpy()[:count, 0], data.contact.worldid.numpy()[:count]
    for w in range(4):
        assert np.any(world == w), "every robot touches the ground"
        np.testing.assert_allclose(friction[world == w], env.friction[w], rtol=1e-6)


def test_a_heavier_body_sinks_faster_against_the_limp_joints_damping_and_the_default_is_unchanged():
    from hexnewton.sim.env import HexapodEnv

    cfg = load_config(["task=hexapod_flat", "env.perturb.body_mass_scale=[0.5,3]"])
    env = HexapodEnv(cfg.env, 4, device="cpu", seed=[0, 1, 2, 3], group_size=1)
    plain = HexapodEnv(load_config(["task=hexapod_flat"]).env, 1, device="cpu")
    base_mass = plain.solver.mjw_model.body_mass.numpy()[0]
    masses = env.solver.mjw_model.body_mass.numpy()
    np.testing.assert_allclose(masses[:, 1], base_mass[1] * env.body_mass_scale, rtol=1e-5)  # the base link
    np.testing.assert_allclose(masses[:, 2:], np.broadcast_to(base_mass[2:], masses[:, 2:].shape))  # legs unchanged
    assert np.all(plain.body_mass_scale == 1.0)

    def heights(e):
        return e.state_0.joint_q.numpy().reshape(e.num_envs, -1)[:, 2].copy()

    start = heights(env)
    for _ in range(3):
        env.step(torch.zeros(4, 18))
    drop = start - heights(env)
    order = np.argsort(env.body_mass_scale)
    assert np.all(np.diff(drop[order]) > 0), (env.body_mass_scale, drop)


def test_a_controller_trained_on_a_randomized_domain_is_evaluated_on_the_plain_one_unless_asked(tmp_path):
    from hexnewton.evaluation.episodes import evaluation_config
    from hexnewton.rl.checkpoints import read_checkpoint

    source = Path(__file__).resolve().parents[1] / "results/study/train/flat/decentralized_s0/model_157.pt"
    data = read_checkpoint(source)
    data["infos"]["config_yaml"] = data["infos"]["config_yaml"].replace(
        "\nenv:\n", "\nenv:\n  perturb:\n    friction: [0.2, 1.5]\n    push_impulse: 0.5\n", 1
    )
    assert "friction: [0.2, 1.5]" in data["infos"]["config_yaml"], "the training config randomizes friction"
    checkpoint = tmp_path / "model_157.pt"
    torch.save(data, checkpoint)
    plain = evaluation_config(checkpoint, "flat", 4, "cpu")
    assert list(plain.env.perturb.friction) == [] and plain.env.perturb.push_impulse == 0.0
    asked = evaluation_config(checkpoint, "flat", 4, "cpu", overrides={"env.perturb.friction": [0.5, 0.5]})
    assert list(asked.env.perturb.friction) == [0.5, 0.5] and asked.env.perturb.push_impulse == 0.0


GROUP_SETTINGS = [
    {"push_impulse": 1.0, "push_interval": 0.1},
    {"failed_leg": 4, "failed_leg_mode": "locked", "action_delay": 1},
    {"body_mass_scale": [2.0, 2.0], "friction": [0.5, 0.5]},
    {"obs_noise": {"segment_positions": 0.02}, "leg_torque_scale": [0.5, 1, 1, 1, 1, 0.5], "failed_leg": 2},
]


def test_groups_of_one_simulator_each_meet_their_own_perturbation_as_a_simulator_of_their_own_would():
    """The levels of a robustness grid side by side: each group's trajectory is the one it has alone."""
    from hexnewton.sim.env import HexapodEnv

    cfg = load_config(["task=hexapod_flat", "env.init_joint_noise=0.05"])
    size, steps = 2, 12
    generator = torch.Generator().manual_seed(3)
    actions = [(torch.rand(size, 18, generator=generator) * 2 - 1) * 0.6 for _ in range(steps)]

    def rollout(env) -> list[np.ndarray]:
        poses = []
        for action in actions:
            obs, *_ = env.step(action.repeat(env.num_groups, 1))
            poses.append(np.concatenate([env.body_poses().numpy()[:, 0].reshape(env.num_envs, -1), obs["policy"]], 1))
        return poses

    together = HexapodEnv(cfg.env, size * 4, device="cpu", seed=[7] * 4, group_size=size, group_perturb=GROUP_SETTINGS)
    shared = rollout(together)
    for k, setting in enumerate(GROUP_SETTINGS):
        alone = rollout(HexapodEnv(cfg.env, size, device="cpu", seed=7, group_perturb=[setting]))
        for step, (a, b) in enumerate(zip(alone, shared)):
            np.testing.assert_allclose(b[k * size : (k + 1) * size], a, atol=1e-5, err_msg=f"group {k}, step {step}")
    # and they do differ from one another: the perturbations act
    unperturbed = rollout(HexapodEnv(cfg.env, size, device="cpu", seed=7))
    for k in range(4):
        assert np.abs(shared[-1][k * size : (k + 1) * size] - unperturbed[-1]).max() > 1e-3, f"group {k}"


@pytest.mark.parametrize(
    "group_perturb, message",
    [
        ([{"failed_leg": 1}], "2 perturbation settings given for 1 groups|1 perturbation settings given for 2 groups"),
        ([{"failed_leg": 1}, {"leg": 3}], "unknown env.perturb keys \\['leg'\\]; accepted: failed_leg"),
        ([{"failed_leg": 1}, {"failed_leg": 6}], "env.perturb.failed_leg must be a leg index 0-5"),
    ],
)
def test_a_group_setting_that_is_not_a_perturbation_is_refused_with_what_is_accepted(group_perturb, message):
    from hexnewton.sim.env import HexapodEnv

    cfg = load_config(["task=hexapod_flat"])
    with pytest.raises(ConfigError, match=message):
        HexapodEnv(cfg.env, 2, device="cpu", group_size=1, group_perturb=group_perturb)


def test_friction_drawn_anew_every_episode_stays_in_its_range_and_alike_for_groups_of_one_seed():
    from hexnewton.sim.env import HexapodEnv

    def frictions(env) -> np.ndarray:
        """(envs, robot geoms) the friction coefficient MuJoCo uses for each of the robot's geoms."""
        geoms = env._robot_geoms().numpy()
        return env.solver.mjw_model.geom_friction.numpy()[:, geoms, 0]

    draws = {}
    for redraw in ("env", "episode"):
        overrides = ["env.perturb.friction=[0.2,1.5]", f"env.perturb.friction_redraw={redraw}", "env.episode_length=2"]
        cfg = load_config(["task=hexapod_flat", *overrides])
        env = HexapodEnv(cfg.env, 8, device="cpu", seed=[3, 3], group_size=4)
        episodes = []
        for _ in range(3):
            mu = frictions(env)
            assert np.all((mu >= 0.2) & (mu <= 1.5)) and np.allclose(mu, mu[:, :1]), "one value per env, in range"
            np.testing.assert_array_equal(mu[:4], mu[4:])  # the second group of seed 3 draws as the first
            episodes.append(mu[:, 0].copy())
            for _ in range(2):  # an episode of two control steps, then the env resets
                env.step(torch.zeros(8, 18))
        draws[redraw] = np.array(episodes)
    assert np.all(draws["env"] == draws["env"][0]), "friction_redraw=env: each env keeps its draw"
    assert np.all(draws["episode"][1:] != draws["episode"][:-1]), "friction_redraw=episode: a new draw every episode"
    assert len(np.unique(draws["episode"][0][:4])) == 4, "each env of a group its own"
    with pytest.raises(ConfigError, match="friction_redraw=episode draws from env.perturb.friction"):
        HexapodEnv(load_config(["task=hexapod_flat", "env.perturb.friction_redraw=episode"]).env, 2, device="cpu")
