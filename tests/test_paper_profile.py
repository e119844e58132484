"""The original study's set-up as settings: the drop reset, a map with nothing beyond its edge, friction per terrain,
the paper tasks and their PPO settings."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from hexnewton.config import EnvCfg, TerrainCfg, load_config
from hexnewton.errors import ConfigError

SMALL_MAP = {"max_height": 0.05, "roughness": 0.5, "size": 4.0, "resolution": 65, "tiles_x": 1, "tiles_y": 1}


def paper_env(num_envs: int, seed=0, group_size=None, terrain: TerrainCfg | None = None, **overrides):
    """A CPU env of hexapod_rough_paper's env settings on a 4 m map (or ``terrain``)."""
    from hexnewton.sim.env import HexapodEnv

    cfg = OmegaConf.to_object(load_config(["task=hexapod_rough_paper"]).env)
    cfg.terrain = terrain or TerrainCfg(name="diamond_square", params=dict(SMALL_MAP), seed=1, friction=1.0)
    cfg.spawn_point = [-1.5, 0.0]
    for key, value in overrides.items():
        setattr(cfg, key, value)
    return HexapodEnv(cfg, num_envs, device="cpu", seed=seed, group_size=group_size)


def test_dropped_robots_start_every_episode_where_they_came_to_rest():
    """reset_mode=drop: each env's robot fell from 1 m and rests on the ground (slow, within its joint ranges, feet on
    the ground); every reset returns it to that state exactly; envs of one seed rest alike, other seeds elsewhere."""
    env = paper_env(6, seed=[3, 3, 7], group_size=2, init_joint_noise=0.1, settle_time=2.0)
    q0, qd0 = env.root_state()[0].clone(), env.root_state()[1].clone()
    joints = env.joint_positions().clone()
    assert np.allclose(q0[:, :2].numpy(), [-1.5, 0.0], atol=0.1), "dropped at the spawn point"
    assert (q0[:, 2] < 0.3).all() and (q0[:, 2] > env.terrain_height(-1.5, 0.0)).all(), "fell from 1 m onto the ground"
    assert qd0.abs().max() < 0.2, "at rest before the first observation"
    lower, upper = torch.as_tensor(env.joint_lower), torch.as_tensor(env.joint_upper)
    assert ((joints >= lower - 0.02) & (joints <= upper + 0.02)).all()
    feet = env.foot_positions()
    ground = env.terrain_height(feet[..., 0], feet[..., 1])
    assert (feet[..., 2] - ground > 0.005).all() and ((feet[..., 2] - ground) < 0.03).sum() >= 6
    torch.testing.assert_close(joints[:2], joints[2:4], atol=1e-4, rtol=0)  # one seed: one start per env index
    assert (joints[0] - joints[1]).abs().max() > 0.02, "the joint noise differs between the envs of a group"
    assert (joints[:2] - joints[4:]).abs().max() > 0.02, "and between seeds"
    generator = torch.Generator().manual_seed(0)
    for _ in range(10):
        env.step(torch.rand(6, 18, generator=generator) * 2 - 1)
    env.reset()
    assert torch.equal(env.root_state()[0], q0) and torch.equal(env.joint_positions(), joints)


@pytest.mark.parametrize("flat", [False, True])
def test_the_drop_settles_to_the_same_rest_state_replayed_from_a_recording_as_launched_step_by_step(flat):
    """The drop's settling runs its first control step launch by launch and replays a recording of it for the rest:
    the robots come to rest in the same state, bit for bit, as where every step is launched, on the map (Newton's
    contacts) and on the plane (MuJoCo Warp's). A recording that ran a step too few or too many would not."""
    terrain = TerrainCfg(name="flat", friction=1.0) if flat else None

    def rest(recorded: bool):
        solver = OmegaConf.to_object(load_config(["task=hexapod_rough_paper"]).env.solver)
        solver.use_cuda_graph = recorded
        env = paper_env(3, seed=5, terrain=terrain, init_joint_noise=0.1, settle_time=0.4, solver=solver)
        assert set(env.build_seconds) == {"model", "buffers", "settle", "capture"}  # the settling timed as a part
        return env.rest_q.numpy().copy(), env.rest_qd.numpy().copy()

    (q_recorded, qd_recorded), (q_launched, qd_launched) = rest(True), rest(False)
    assert np.array_equal(q_recorded, q_launched) and np.array_equal(qd_recorded, qd_launched)
    assert np.abs(qd_launched).max() > 1e-3, "still moving after 0.4 s: the step count shows in the state"


@pytest.mark.parametrize("physics_dt,substeps", [(0.01, 4), (0.02, 2)])
def test_a_drop_that_diverges_is_refused_with_the_physics_step_named(physics_dt, substeps):
    """With physics steps of 10 or 20 ms the reference robot's drop onto the map diverges (at 10 ms to a non-finite
    state, at 20 ms to finite positions thousands of km away, on this CPU): every episode would start from there; the
    build says so instead."""
    with pytest.raises(ConfigError, match=rf"diverged: 2 of 2 .*env\.physics_dt={physics_dt} s"):
        paper_env(2, physics_dt=physics_dt, decimation=substeps)


def test_a_robot_that_walks_off_the_map_earns_nothing_more_and_runs_to_the_step_limit():
    """off_terrain=no_progress: past the edge the robot falls onto the catch plane, no guard fires, its reward is 0
    for the rest of the episode, which ends at its step limit, counted as off the terrain; the other env walks on."""
    from hexnewton.sim.env import END_REASONS
    from hexnewton.sim.scene import CATCH_PLANE_DEPTH

    env = paper_env(2, episode_length=40, settle_time=0.5)
    pose, velocity = env.root_state()
    pose[0, 0] = 2.3  # past the +x edge of the 4 m map
    velocity[0, 0] = 1.0  # moving on forwards: its reward would be positive
    env.refresh()
    rewards, lowest = [], np.inf
    for step in range(39):
        obs, reward, done, extras = env.step(torch.zeros(2, 18))
        rewards.append(reward.clone())
        lowest = min(lowest, float(env.root_state()[0][0, 2]))
        assert not done.any(), f"no episode ends before the step limit (step {step})"
    obs, reward, done, extras = env.step(torch.zeros(2, 18))
    assert done.tolist() == [1, 1] and extras["time_outs"].tolist() == [1, 1]
    assert torch.stack(rewards)[:, 0].abs().max() == 0.0, "nothing earned off the map"
    floor = float(env.terrain.heights.min()) - CATCH_PLANE_DEPTH
    assert floor - 0.05 < lowest < float(env.terrain.heights.min()) - 0.5, "it fell and the catch plane holds it"
    assert env.pop_guard_count() == 0
    assert [END_REASONS[int(code)] for code in env.final_episode_buf[:, 3]] == ["off_terrain", "time_out"]
    stats = env.pop_episode_stats()[0]
    from hexnewton.sim.kernels import STAT_NAMES

    row = dict(zip(STAT_NAMES, stats))
    assert (row["episodes"], row["off_terrain"], row["time_out"]) == (2, 1, 1)


def test_past_the_edge_a_tumbling_robot_runs_to_the_step_limit_where_on_the_map_the_guard_ends_it():
    """The speed guard ends an episode whose body moves unphysically fast on the map; past a no-progress map's edge
    (falling onto the catch plane, where nothing is earned) the same speed lets the episode run to its step limit."""
    from hexnewton.sim.env import END_REASONS

    env = paper_env(2, episode_length=10, settle_time=0.5)
    pose, velocity = env.root_state()
    pose[0, 0] = 2.3  # past the +x edge of the 4 m map, in the air above the catch plane
    pose[:, 2] += 0.3
    velocity[:, 1] = 2.0 * env.cfg.max_lin_speed  # both fly sideways twice as fast as the guard allows
    env.refresh()
    obs, reward, done, extras = env.step(torch.zeros(2, 18))
    assert done.tolist() == [0, 1], "the robot on the map is guarded, the one past the edge walks on"
    assert END_REASONS[int(env.final_episode_buf[1, 3])] == "guarded_reset"
    for _ in range(9):
        obs, reward, done, extras = env.step(torch.zeros(2, 18))
    assert done[0] == 1 and END_REASONS[int(env.final_episode_buf[0, 3])] == "off_terrain"
    assert int(env.final_episode_buf[0, 1]) == 10, "to the step limit"
    assert torch.isfinite(env.final_episode_buf[0]).all()


def test_a_truncating_map_still_ends_the_episode_near_the_edge():
    env = paper_env(1, episode_length=40, settle_time=0.2, off_terrain="truncate")
    pose, _ = env.root_state()
    pose[0, 0] = 1.8  # within 0.5 m of the +x edge
    env.refresh()
    obs, reward, done, extras = env.step(torch.zeros(1, 18))
    assert done.tolist() == [1] and extras["time_outs"].tolist() == [1]


def test_the_ground_has_the_friction_its_terrain_asks_for():
    """MuJoCo takes the larger of two shapes' friction: the robot's is 1, the ground's decides."""
    from hexnewton.sim.env import HexapodEnv

    for friction in (1.0, 10.0):
        env = HexapodEnv(EnvCfg(terrain=TerrainCfg(name="flat", friction=friction)), 1, device="cpu")
        geom_friction = env.solver.mjw_model.geom_friction.numpy()[0, :, 0]
        assert geom_friction.max() == pytest.approx(friction) and geom_friction.min() == pytest.approx(1.0)


def test_spawn_points_off_the_map_and_unknown_modes_are_refused():
    with pytest.raises(ConfigError, match="spawn_point"):
        _spawn(5.0)
    for key, value in (("env.reset_mode", "fall"), ("env.off_terrain", "wrap")):
        with pytest.raises(ConfigError, match=f"unknown {key}"):
            load_config(["task=hexapod_rough_paper", f"{key}={value}"])
    with pytest.raises(ConfigError, match="env.terrain.friction"):
        paper_env(1, terrain=TerrainCfg(name="flat", friction=0.0))


def _spawn(x: float):
    from hexnewton.sim.env import HexapodEnv

    cfg = OmegaConf.to_object(load_config(["task=hexapod_rough_paper"]).env)
    cfg.terrain = TerrainCfg(name="diamond_square", params=dict(SMALL_MAP), seed=1)
    cfg.spawn_point = [x, 0.0]
    return HexapodEnv(cfg, 1, device="cpu")


def test_paper_tasks_are_one_setting_on_two_grounds():
    """hexapod_rough_paper extends hexapod_flat_paper: they differ in the terrain alone; the PPO settings are the
    original's: 1024 samples per update in 32 minibatches of 32, 10 epochs, 5000 updates, lr 1e-4 constant."""
    flat, rough = (
        OmegaConf.to_container(load_config([f"task={t}"])) for t in ("hexapod_flat_paper", "hexapod_rough_paper")
    )
    assert flat.pop("task") == "hexapod_flat_paper" and rough.pop("task") == "hexapod_rough_paper"
    assert flat["env"].pop("terrain") == {"name": "flat", "params": {}, "seed": 0, "friction": 10.0, "module": None}
    terrain = rough["env"].pop("terrain")
    assert (terrain["params"]["tiles_x"], terrain["params"]["tiles_y"], terrain["friction"]) == (1, 1, 1.0)
    assert flat == rough
    ppo = flat["ppo"]
    samples = flat["num_envs"] * ppo["num_steps_per_env"]
    assert (samples, samples // ppo["num_mini_batches"], ppo["num_learning_epochs"], flat["max_iterations"]) == (
        1024,
        32,
        10,
        5000,
    )
    assert (ppo["learning_rate"], ppo["schedule"], ppo["adam_eps"]) == (1e-4, "fixed", 1e-5)
    assert flat["policy"]["init_std"] * flat["env"]["torque_limit"] == pytest.approx(1.0, abs=1e-5)  # 1 N·m


def test_a_task_that_extends_a_missing_or_itself_is_refused(tmp_path, monkeypatch):
    import hexnewton.config as config

    monkeypatch.setattr(config, "TASKS_DIR", tmp_path)
    (tmp_path / "a.yaml").write_text("extends: b\n")
    (tmp_path / "b.yaml").write_text("extends: a\n")
    (tmp_path / "c.yaml").write_text("extends: nowhere\n")
    with pytest.raises(ConfigError, match="extends itself"):
        load_config(["task=a"])
    with pytest.raises(ConfigError, match="unknown task 'nowhere' \\(extended by c\\)"):
        load_config(["task=c"])


def test_the_sparse_and_the_dense_constraint_jacobian_step_alike_with_closed_form_contacts():
    """env.solver.jacobian changes how the constraint Jacobian is stored, not the physics: from the same standing start
    on a map, where every contact of the legs and the body is found in closed form (shapes MuJoCo Warp's own sizing of
    the sparse storage knows no contacts of), two control steps of the same torques end in the same state to float
    rounding, with contacts active; dropped contact rows would leave the sparse robot falling through them."""
    generator = torch.Generator().manual_seed(0)
    torques = [torch.rand(2, 18, generator=generator) * 2 - 1 for _ in range(2)]
    ends = {}
    for jacobian in ("dense", "sparse"):
        task = load_config(["task=hexapod_rough_paper", f"env.solver.jacobian={jacobian}"])
        env = paper_env(2, reset_mode="stand", solver=OmegaConf.to_object(task.env).solver)
        assert env.solver.mjw_model.is_sparse == (jacobian == "sparse")
        for action in torques:
            env.step(action)
        assert int(env.solver.mjw_data.nefc.numpy().sum()) > 0, "contacts active"
        ends[jacobian] = (env.root_state()[0].clone(), env.joint_positions().clone())
    for dense, sparse in zip(ends["dense"], ends["sparse"]):
        torch.testing.assert_close(sparse, dense, rtol=0, atol=1e-4)


def test_adam_epsilon_reaches_the_optimizer():
    from hexnewton.rl.training import build_training

    runner, _ = build_training(
        load_config(["num_envs=2", "ppo.num_steps_per_env=4", "ppo.adam_eps=1e-5"]), log_dir=None
    )
    assert {group["eps"] for group in runner.alg.optimizer.param_groups} == {1e-5}


def test_every_setting_the_two_profiles_differ_in_belongs_to_one_factor():
    """The ablation can only switch what a factor names: no difference between the paper and the scaled tasks may
    fall outside the factors, and swapping every training factor gives the scaled task's settings, apart from those
    that only change how a run executes (the paper tasks' sparse constraint Jacobian)."""
    from hexnewton.config import EXECUTION_ONLY_OVERRIDES, flatten
    from hexnewton.evaluation.episodes import EVAL_INIT_JOINT_NOISE
    from hexnewton.study.profiles import FACTORS, PROFILES, config_for, differing_keys, factor_of

    differing = differing_keys()
    assert differing["flat"] and differing["rough"]
    for kind, keys in differing.items():
        assert {key: factor_of(key) for key in keys if factor_of(key) is None} == {}, kind
    assert factor_of("ppo.learning_rate") == "ppo" and factor_of("env.terrain.params.tiles_x") == "map"
    training = [f for f in FACTORS if f != "evaluation"]
    for terrain, task in (("flat", "hexapod_flat"), ("rough_010", "hexapod_rough")):
        every = flatten(OmegaConf.to_container(config_for("paper", terrain, training)))
        scaled = flatten(OmegaConf.to_container(load_config([f"task={task}"])))
        aside = {"task", *EXECUTION_ONLY_OVERRIDES}
        assert {k: v for k, v in every.items() if k not in aside} == {k: v for k, v in scaled.items() if k not in aside}
        assert every["env.solver.jacobian"] == "sparse", "the variants run as fast as the paper profile"
    assert PROFILES["scaled"].evaluation_joint_noise == EVAL_INIT_JOINT_NOISE


def test_a_fall_is_recorded_where_the_paper_profile_does_not_end_the_episode_on_it():
    """The paper's episodes end on self-collision or the step limit alone; a robot whose body comes down onto the
    ground still counts as fallen (the robustness grid's falls), one that stands does not, and one that never stood
    up (the drop's rest pose, the body lying on the ground, under zero torques) has not fallen."""
    from hexnewton.evaluation.episodes import run_episodes, summarize
    from hexnewton.sim.env import HexapodEnv
    from hexnewton.sim.kernels import FALL_FLIPPED, FALL_TOUCHED

    def limp(task: str) -> dict:
        env = HexapodEnv(load_config([f"task={task}"]).env, 2, device="cpu")
        results, _ = run_episodes(env, lambda obs: torch.zeros(2, 18), max_steps=60)
        return results

    lying = limp("hexapod_flat_paper")  # the drop's rest pose: the 8.78 kg robot's body is on the ground throughout
    assert list(lying["end_reason"]) == ["time_out", "time_out"] and list(lying["fell"]) == [0, 0]
    assert summarize(lying)["falls"] == 0 and summarize(lying)["flips"] == 0
    env = HexapodEnv(load_config(["task=hexapod_flat_paper"]).env, 2, device="cpu")
    pose, _ = env.root_state()
    pose[0, 2] += 0.1  # env 0 10 cm above its rest pose, clear of the ground: it lands on its body
    pose[1, 2] += 0.3
    pose[1, 3:7] = torch.tensor([1.0, 0.0, 0.0, 0.0])  # env 1 upside down: a flip, and the episode goes on
    env.refresh()
    for _ in range(20):
        _, _, dones, _ = env.step(torch.zeros(2, 18))
        assert not dones.any()
    assert env.fell_buf.tolist()[0] == FALL_TOUCHED and env.fell_buf.tolist()[1] & FALL_FLIPPED
    scaled = limp("hexapod_flat")  # the damped 2.08 kg robot stands on zero torque for 2.4 s
    assert list(scaled["fell"]) == [0, 0] and summarize(scaled)["falls"] == 0
