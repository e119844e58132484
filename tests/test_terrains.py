"""Terrains: diamond-square properties, robots resting on a height field, contact capacity, the README example."""

import re
import warnings

import numpy as np
import pytest
import torch
from conftest import REPO, make_env, step_with_random_actions

from hexnewton.errors import ConfigError
from hexnewton.evaluation.episodes import EVAL_SEED, evaluation_config, load_policy, run_episodes
from hexnewton.sim.env import END_REASONS
from hexnewton.sim.kernels import STAT_NAMES
from hexnewton.sim.terrains import diamond_square, make_terrain, terrain_names


def test_diamond_square_size_range_and_determinism():
    t = diamond_square(seed=3, max_height=0.1, resolution=65, size=20.0)
    assert t.heights.shape == (65, 65)
    assert t.heights.min() == pytest.approx(0.0, abs=1e-7) and t.heights.max() == pytest.approx(0.1, rel=1e-6)
    assert np.array_equal(t.heights, diamond_square(seed=3, max_height=0.1, resolution=65).heights)
    assert not np.array_equal(t.heights, diamond_square(seed=4, max_height=0.1, resolution=65).heights)
    assert t.cell_size == pytest.approx(20.0 / 64)


def test_roughness_raises_small_scale_variation():
    def neighbour_difference(roughness):
        h = diamond_square(seed=0, max_height=0.1, roughness=roughness, resolution=129).heights
        return np.mean(np.abs(np.diff(h, axis=0))) + np.mean(np.abs(np.diff(h, axis=1)))

    smooth, medium, rough = (neighbour_difference(r) for r in (0.3, 0.5, 0.8))
    assert smooth < medium < rough


def test_bad_terrain_parameters():
    with pytest.raises(ConfigError, match="registered terrains"):
        make_terrain("moon")
    with pytest.raises(ConfigError, match="max_height must be > 0"):
        make_terrain("diamond_square", {"max_height": 0.0})
    with pytest.raises(ConfigError, match="resolution must be 2\\*\\*k \\+ 1"):
        make_terrain("diamond_square", {"resolution": 100})
    with pytest.raises(ConfigError, match="no parameters"):
        make_terrain("diamond_square", {"height": 0.1})


def test_height_field_with_nan_is_rejected():
    from hexnewton.sim.terrains import Terrain, register_terrain

    @register_terrain("_nan_test")
    def nan_terrain(seed: int = 0) -> Terrain:
        h = np.zeros((9, 9), np.float32)
        h[4, 4] = np.nan
        return Terrain(heights=h, size_x=4.0, size_y=4.0, spawn_box=(-1, 1, -1, 1))

    with pytest.raises(ConfigError, match="non-finite"):
        make_terrain("_nan_test")


def test_too_coarse_terrain_is_rejected():
    with pytest.raises(ConfigError, match="cell size"):
        make_env(
            1, terrain=None, terrain_override={"name": "diamond_square", "params": {"resolution": 5, "size": 20.0}}
        )


@pytest.fixture(scope="module")
def rough_env():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = make_env(16, terrain="rough_010", action_mode="position")
    env.build_warnings = [str(w.message) for w in caught]
    return env


def _feet_above_ground(env) -> np.ndarray:
    """How far each foot sphere's bottom is above the terrain under its centre [m], per env and leg."""
    feet = env.foot_positions()
    return feet[..., 2] - env._np_geometry["foot_radius"] - env.terrain_height(feet[..., 0], feet[..., 1])


def _assert_robots_stand(env, feet: int = 4) -> None:
    """Robots holding the default pose for 2 s on a height map: none ends, no foot sinks into the ground, each has
    at least ``feet`` feet on it and its base more than 5 cm above the ground under it."""
    env.reset()
    zero = torch.zeros(env.num_envs, env.num_actions)
    for _ in range(50):  # 2 s
        _, _, dones, _ = env.step(zero)
        assert not dones.any()
    assert np.all(_feet_above_ground(env) > -0.01), "feet penetrate the height field"
    assert np.all(env.foot_contact.numpy().sum(1) >= feet), "a standing hexapod has most feet on the ground"
    base = env.body_poses()[:, 0, :3].numpy()
    assert np.all(base[:, 2] > env.terrain_height(base[:, 0], base[:, 1]) + 0.05), base


def test_robots_rest_on_rough_terrain(rough_env):
    """With the default leg contacts, this project's closed-form ones (env.solver.leg_contacts=closed_form)."""
    assert rough_env.leg_contacts is not None
    _assert_robots_stand(rough_env)


def test_robots_rest_on_rough_terrain_with_newtons_leg_contacts():
    from hexnewton.config import SolverCfg

    env = make_env(4, terrain="rough_010", action_mode="position", solver=SolverCfg(leg_contacts="newton"))
    assert env.leg_contacts is None
    _assert_robots_stand(env)


def test_no_contacts_dropped_on_height_field(rough_env):
    env = rough_env
    env.reset()
    step_with_random_actions(env, 30, torch.Generator().manual_seed(0))
    assert not env.contacts_overflowed()
    assert not [m for m in env.build_warnings if "nconmax" in m or "njmax" in m or "exceeded" in m]


def test_readme_terrain_example_builds_and_steps():
    readme = (REPO / "README.md").read_text()
    match = re.search(r"## Adding a terrain.*?```python\n(.*?)```", readme, re.S)
    assert match, "README.md lost its 'Adding a terrain' example"
    namespace = {}
    exec(compile(match.group(1), "README.md", "exec"), namespace)
    assert "stairs" in terrain_names()
    terrain = make_terrain("stairs", {"step_height": 0.04})
    assert terrain.heights.max() > 0.03
    env = make_env(
        2, terrain=None, terrain_override={"name": "stairs", "params": {"step_height": 0.04}}, action_mode="position"
    )
    for _ in range(5):
        obs, reward, _, _ = env.step(torch.zeros(2, env.num_actions))
    assert torch.all(torch.isfinite(obs["policy"])) and torch.all(torch.isfinite(reward))


def test_tiled_map_repeats_the_map_mirrored_and_stays_continuous():
    one = diamond_square(seed=5, max_height=0.1, resolution=33, size=8.0)
    three = diamond_square(seed=5, max_height=0.1, resolution=33, size=8.0, tiles_x=3)
    h1, h3 = one.heights, three.heights
    assert h3.shape == (33, 3 * 32 + 1)
    assert (three.size_x, three.size_y) == (24.0, 8.0) and three.cell_size == pytest.approx(one.cell_size)
    assert np.array_equal(h3[:, :33], h1)  # first copy as is
    assert np.array_equal(h3[:, 32:65], h1[:, ::-1])  # second mirrored, sharing the seam column
    assert np.array_equal(h3[:, 64:], h1)
    steps = np.abs(np.diff(h3, axis=1))
    assert steps.max() <= np.abs(np.diff(h1, axis=1)).max()  # no step at a seam beyond the map's own
    x0, x1, y0, y1 = three.spawn_box
    assert -12.0 < x0 < x1 < -12.0 + 3.0 and -4.0 < y0 < y1 < 4.0  # near the -x edge, inside the narrow side
    with pytest.raises(ConfigError, match="tiles_x must be a whole number >= 1"):
        make_terrain("diamond_square", {"tiles_x": 0})


def test_tiling_along_y_keeps_the_original_in_the_middle_and_the_spawn_box():
    one = diamond_square(seed=5, max_height=0.1, resolution=33, size=8.0, tiles_x=3)
    wide = diamond_square(seed=5, max_height=0.1, resolution=33, size=8.0, tiles_x=3, tiles_y=3)
    h1, h3 = one.heights, wide.heights
    assert h3.shape == (3 * 32 + 1, 3 * 32 + 1) and (wide.size_x, wide.size_y) == (24.0, 24.0)
    assert np.array_equal(h3[32:65], h1)  # the middle copy is the map as it was, at the same y
    assert np.array_equal(h3[:33], h1[::-1]) and np.array_equal(h3[64:], h1[::-1])  # mirrored either side
    assert np.abs(np.diff(h3, axis=0)).max() <= np.abs(np.diff(h1, axis=0)).max()  # no step at a seam
    assert wide.spawn_box == one.spawn_box and wide.cell_size == pytest.approx(one.cell_size)
    # the same ground under the same (x, y), sampled as the kernels sample it (bilinearly: the wider map's grid
    # coordinate differs in the last bits of its fraction, 1e-17 m in height; the float32 heights resolve 1e-8 m)
    x = np.array([-11.0, -3.3, 0.0, 5.1, 11.0])
    y = np.array([-3.9, -1.2, 0.0, 2.5, 3.9])
    np.testing.assert_allclose(wide.height_at(x, y), one.height_at(x, y), rtol=0, atol=1e-12)
    for bad in (0, 2):
        with pytest.raises(ConfigError, match="tiles_y must be an odd whole number >= 1"):
            make_terrain("diamond_square", {"tiles_y": bad})


def test_rough_terrains_leave_a_whole_episode_of_ground_ahead():
    """The training task's map and the evaluation maps: walking cuts no episode short at an edge."""
    from hexnewton.config import eval_terrain, load_config

    env = load_config(task="hexapod_flat").env
    episode_s = env.episode_length * env.decimation * env.physics_dt  # 1024 steps of 0.04 s
    specs = [eval_terrain(name) for name in ("rough_005", "rough_010", "rough_015")]
    specs.append(load_config(task="hexapod_rough").env.terrain)
    for spec in specs:
        terrain = make_terrain(spec.name, dict(spec.params), seed=spec.seed)
        ahead = terrain.size_x / 2 - terrain.spawn_box[1]
        assert ahead > 1.2 * episode_s  # [m]: at 1.2 m/s, twice the study's fastest walkers' mean speed
        aside = terrain.size_y / 2 - terrain.spawn_box[3]
        assert aside > 0.5 * 1.2 * episode_s  # [m]: a 1.2 m/s walker may drift sideways at up to 30 degrees


def test_leaving_the_height_map_is_a_truncation_named_off_terrain(rough_env):
    env = rough_env
    env.reset()
    env.pop_episode_stats()
    pose, _ = env.root_state()
    edge_x = 0.5 * env.terrain.size_x - 0.3  # [m] inside the map, but within the kernel's 0.5 m margin
    pose[2, 0] = edge_x
    pose[2, 2] = float(env.terrain_height(np.array([edge_x]), pose[2:3, 1].numpy())[0]) + env.stand_height + 0.05
    env.refresh()
    _, _, dones, extras = env.step(torch.zeros(env.num_envs, env.num_actions))
    assert dones.nonzero().flatten().tolist() == [2]
    assert extras["time_outs"][2] == 1, "leaving the map is bootstrapped like a time-out, not punished"
    assert END_REASONS[int(env.final_episode_buf[2, 3].item())] == "off_terrain"
    stats = dict(zip(STAT_NAMES, env.pop_episode_stats().sum(0)))
    assert stats["episodes"] == 1 and stats["off_terrain"] == 1 and stats["time_out"] == 0


FLAT_CONTROLLER = REPO / "results" / "study" / "train" / "flat" / "decentralized_s0" / "model_157.pt"


def _walk(terrain: str, overrides: dict, steps: int = 150) -> dict:
    """A controller trained on the plane, 4 envs for ``steps`` control steps (6 s) from the evaluation starts."""
    cfg = evaluation_config(FLAT_CONTROLLER, terrain, 4, "cpu", overrides={"seed": EVAL_SEED, **overrides})
    env, _, policy = load_policy(FLAT_CONTROLLER, cfg)
    results, _ = run_episodes(env, policy, max_steps=steps)
    assert not env.contacts_overflowed()
    return results


def test_a_flat_height_field_is_walked_like_the_plane():
    """A height field 1 mm high is ground like the plane: a controller that walks on the plane walks as far on it,
    without falling. (With MuJoCo Warp 3.17's own height-field contacts, env.solver.contacts=mujoco, the same
    controller walked 1.3 m in these 150 steps against 4.1 m on the plane: hexnewton.sim.scene.contact_pipeline.)"""
    plane = _walk("flat", {})
    field = _walk("rough_010", {"env.terrain.params.max_height": 0.001})
    assert list(field["end_reason"]) == ["time_out"] * 4, f"episodes ended early on a flat height field: {field}"
    assert field["distance"].mean() > 0.8 * plane["distance"].mean(), (field["distance"], plane["distance"])


def _rough_poses_of_first_group(
    groups: int, sorted_contacts: bool, steps: int = 6, closed_form: bool = False
) -> torch.Tensor:
    """Base poses of the first 2 envs after ``steps`` control steps of the same random torques on rough_010, in a
    simulator of ``groups`` x 2 envs whose groups start alike (as the study evaluates controllers side by side); the
    legs' contacts by Newton's pipeline, or (``closed_form``) the legs' and the boxes' in closed form."""
    from hexnewton.config import SolverCfg

    which = "closed_form" if closed_form else "newton"
    env = make_env(
        2 * groups,
        seed=[EVAL_SEED] * groups,
        group_size=2,
        terrain="rough_010",
        init_joint_noise=0.05,
        solver=SolverCfg(sorted_contacts=sorted_contacts, leg_contacts=which, box_contacts=which),
    )
    assert env.contact_pipeline == "newton"
    env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(steps):
        env.step((torch.rand(2, env.num_actions, generator=gen) * 2 - 1).repeat(groups, 1))
    return env.body_poses()[:2, 0].clone()


def test_an_episode_on_a_height_field_does_not_depend_on_how_many_worlds_share_the_simulator():
    """With Newton's contacts sorted (env.solver.sorted_contacts=true) the first group's robots move
    bit for bit alike beside 0 or 2 other groups. Unsorted, the contacts' order depends on the number of worlds, and
    the poses differed from the first step on (4.7e-10 m, 0.4 m after 40 steps, on the CPU); two CPU evaluations of
    the same controllers on rough_010 gave different episodes that way."""
    alone = _rough_poses_of_first_group(1, sorted_contacts=True)
    beside_others = _rough_poses_of_first_group(3, sorted_contacts=True)
    assert torch.equal(alone, beside_others), (alone - beside_others).abs().max()


def test_with_every_robot_contact_in_closed_form_an_episode_does_not_depend_on_the_worlds_unsorted():
    """The legs' and the boxes' contacts in closed form, each in a fixed slot: Newton's pipeline finds none of the
    robot's, and the first group's robots move bit for bit alike beside 0 or 2 other groups without sorting (with
    the legs' contacts by Newton's pipeline, unsorted, they do not)."""
    alone = _rough_poses_of_first_group(1, sorted_contacts=False, steps=20, closed_form=True)
    beside_others = _rough_poses_of_first_group(3, sorted_contacts=False, steps=20, closed_form=True)
    assert torch.equal(alone, beside_others), (alone - beside_others).abs().max()


def test_sorted_contacts_beyond_what_newton_can_sort_are_refused_by_name():
    """Newton 1.8 sorts at most 2**20 - 1 triangle pairs; more worlds than that holds at
    SORTED_CONTACTS_MIN_TRIANGLE_PAIRS_PER_WORLD each are refused before building."""
    from hexnewton.config import SolverCfg
    from hexnewton.sim.scene import (
        SORTED_CONTACTS_MAX_ENVS,
        SORTED_CONTACTS_MAX_TRIANGLE_PAIRS,
        SORTED_CONTACTS_MIN_TRIANGLE_PAIRS_PER_WORLD,
    )

    assert SORTED_CONTACTS_MAX_ENVS * SORTED_CONTACTS_MIN_TRIANGLE_PAIRS_PER_WORLD <= SORTED_CONTACTS_MAX_TRIANGLE_PAIRS
    with pytest.raises(
        ConfigError, match=rf"sorted_contacts=true takes at most {SORTED_CONTACTS_MAX_ENVS} envs.*sorted_contacts=false"
    ):
        make_env(SORTED_CONTACTS_MAX_ENVS + 1, terrain="rough_010", solver=SolverCfg(sorted_contacts=True))


def test_a_sorted_pipeline_holds_no_more_triangle_pairs_than_newton_sorts(monkeypatch):
    """Where NEWTON_TRIANGLE_PAIRS_PER_WORLD for every world would pass Newton's sorting limit, a sorted pipeline is
    built with the limit (the worlds share it) instead of failing in Newton; an unsorted one keeps the full budget."""
    import hexnewton.sim.scene as scene_module
    from hexnewton.config import SolverCfg

    monkeypatch.setattr(scene_module, "NEWTON_TRIANGLE_PAIRS_PER_WORLD", 1 << 19)  # 2 worlds: 2**20, one too many
    for sorted_contacts, held in ((True, scene_module.SORTED_CONTACTS_MAX_TRIANGLE_PAIRS), (False, 1 << 20)):
        env = make_env(2, terrain="rough_010", solver=SolverCfg(sorted_contacts=sorted_contacts))
        assert env.collision_pipeline.narrow_phase.max_triangle_pairs == held


def test_a_controllers_rough_evaluation_is_the_same_alone_and_beside_another():
    """The study evaluates many controllers in one simulator and, resumed, only the unfinished ones, and
    scripts/evaluate.py one alone: on a height field a controller's episodes must not depend on which others share
    it. evaluation_config sorts Newton's contacts (up to SORTED_CONTACTS_MAX_ENVS envs) for that; unsorted they
    differed."""
    from hexnewton.evaluation.episodes import evaluate_side_by_side
    from hexnewton.sim.scene import SORTED_CONTACTS_MAX_ENVS

    episodes, steps = 2, 40
    other = REPO / "results" / "study" / "train" / "flat" / "decentralized_s1" / "model_157.pt"
    assert all(
        evaluation_config(FLAT_CONTROLLER, "rough_010", n * episodes, "cpu").env.solver.sorted_contacts for n in (1, 2)
    )
    assert not evaluation_config(
        FLAT_CONTROLLER, "rough_010", SORTED_CONTACTS_MAX_ENVS + 1, "cpu"
    ).env.solver.sorted_contacts
    (alone,) = evaluate_side_by_side([FLAT_CONTROLLER], "rough_010", episodes, "cpu", max_steps=steps)
    _, beside_another = evaluate_side_by_side([other, FLAT_CONTROLLER], "rough_010", episodes, "cpu", max_steps=steps)
    # and as scripts/evaluate.py runs one controller
    cfg = evaluation_config(FLAT_CONTROLLER, "rough_010", episodes, "cpu", overrides={"seed": EVAL_SEED})
    env, _, policy = load_policy(FLAT_CONTROLLER, cfg)
    returns = [alone["return"], beside_another["return"], run_episodes(env, policy, max_steps=steps)[0]["return"]]
    assert np.array_equal(returns[0], returns[1]) and np.array_equal(returns[0], returns[2]), returns


def _rough_walk_with_contacts(solver, steps: int = 25):
    """2 robots under the same random torques on rough_010 for ``steps`` control steps (they land after about 5):
    the env, the contacts Newton's pipeline reported over the steps, and the shape types that touched the ground."""
    import newton

    env = make_env(2, seed=EVAL_SEED, terrain="rough_010", init_joint_noise=0.05, solver=solver)
    env.reset()
    shape_type = env.model.shape_type.numpy()
    terrain_type = int(newton.GeoType.HFIELD)
    gen = torch.Generator().manual_seed(0)
    reported, touching = 0, set()
    for _ in range(steps):
        env.step(torch.rand(2, env.num_actions, generator=gen) * 2 - 1)
        found = env.newton_contacts
        count = int(found.rigid_contact_count.numpy()[0])
        reported += count
        for shapes in (found.rigid_contact_shape0.numpy()[:count], found.rigid_contact_shape1.numpy()[:count]):
            touching |= {int(t) for t in shape_type[shapes] if t != terrain_type}
    return env, reported, touching


def test_a_smaller_contact_gap_reports_fewer_contacts_and_moves_the_robots_alike():
    """Halving each shape's gap (0.01 -> 0.005 m) drops contacts reported while the shapes are still apart, and the
    sorted contacts that remain move the robots bit for bit alike."""
    from hexnewton.config import SolverCfg

    wide, reported_wide, _ = _rough_walk_with_contacts(
        SolverCfg(sorted_contacts=True, contact_gap=0.01, leg_contacts="newton")
    )
    narrow, reported_narrow, _ = _rough_walk_with_contacts(
        SolverCfg(sorted_contacts=True, contact_gap=0.005, leg_contacts="newton")
    )
    assert 0 < reported_narrow < reported_wide
    poses_wide, poses_narrow = wide.body_poses(), narrow.body_poses()
    assert torch.equal(poses_wide, poses_narrow), (poses_wide - poses_narrow).abs().max()


def test_feet_and_body_alone_collide_with_a_height_field_when_asked():
    """env.solver.height_field_colliders=feet_and_body: no leg capsule touches the ground and the feet still carry the
    robots (spheres in contact, no foot sunk into the ground, bases above it); by default capsules touch too."""
    import newton

    from hexnewton.config import SolverCfg

    capsule, sphere = int(newton.GeoType.CAPSULE), int(newton.GeoType.SPHERE)
    env, reported, touching = _rough_walk_with_contacts(SolverCfg(height_field_colliders="feet_and_body"))
    assert reported > 0 and sphere in touching and capsule not in touching, touching
    assert np.all(_feet_above_ground(env) > -0.01)
    base = env.body_poses()[:, 0, :3].numpy()
    assert np.all(base[:, 2] > env.terrain_height(base[:, 0], base[:, 1]) + 0.03), base
    _, _, touching_all = _rough_walk_with_contacts(SolverCfg())
    assert capsule in touching_all, touching_all


def test_closed_form_leg_contacts_carry_the_robots():
    """env.solver.leg_contacts=closed_form: under random torques the feet and the leg capsules touch the ground through
    this project's kernel, no foot sinks into it, the bases stay above it and no contact is dropped (standing on them:
    test_robots_rest_on_rough_terrain, the default)."""
    import newton

    from hexnewton.config import SolverCfg

    env, reported, touching = _rough_walk_with_contacts(SolverCfg(leg_contacts="closed_form"))
    assert reported > 0 and {int(newton.GeoType.SPHERE), int(newton.GeoType.CAPSULE)} <= touching, touching
    assert np.all(_feet_above_ground(env) > -0.01)
    base = env.body_poses()[:, 0, :3].numpy()
    assert np.all(base[:, 2] > env.terrain_height(base[:, 0], base[:, 1]) + 0.03), base
    assert not env.contacts_overflowed()


@pytest.mark.slow
def test_unreduced_height_field_contacts_are_more_and_still_carry_the_robots():
    """env.solver.reduce_contacts=false: Newton passes one contact per touching cell triangle instead of merging a
    shape's contacts with the height field into a few; more contacts, and still no foot sunk into the ground."""
    from hexnewton.config import SolverCfg

    _, reported_reduced, _ = _rough_walk_with_contacts(SolverCfg(leg_contacts="newton"))
    env, reported_all, _ = _rough_walk_with_contacts(SolverCfg(reduce_contacts=False, leg_contacts="newton"))
    assert reported_all > reported_reduced > 0
    assert np.all(_feet_above_ground(env) > -0.01)


def test_bumpy_maps_are_uneven_at_the_robots_scale_and_the_papers_are_not():
    """The paper-like maps vary by a few millimetres under a 0.4 m footprint (rough_010: median slope 0.39 deg, 3.2 mm);
    the bumpy ones by centimetres, on a finer grid."""
    from hexnewton.config import eval_terrain
    from hexnewton.sim.terrains import surface_statistics

    def stats(name):
        cfg = eval_terrain(name)
        return surface_statistics(make_terrain(cfg.name, dict(cfg.params), seed=cfg.seed))

    rough, flat = stats("rough_010"), stats("flat")
    assert rough["median_slope_deg"] < 1.0 and rough["median_relief_m"] < 0.005 and rough["cell_m"] > 0.07
    assert flat == {"cell_m": 0.0, "median_slope_deg": 0.0, "p90_slope_deg": 0.0, "median_relief_m": 0.0}
    for name in ("bumpy_2cm", "bumpy_4cm"):
        bumpy = stats(name)
        assert 0.015 <= bumpy["cell_m"] <= 0.05 and bumpy["median_slope_deg"] > 5.0 and bumpy["median_relief_m"] > 0.015
        assert bumpy["p90_slope_deg"] > bumpy["median_slope_deg"]


def test_robots_rest_on_the_bumpy_map():
    """On one copy of bumpy_2cm (the robots spawn on the same ground as on the tiled evaluation map, in less time)."""
    from hexnewton.config import eval_terrain

    bumpy = eval_terrain("bumpy_2cm")
    one_copy = {"name": bumpy.name, "params": {**dict(bumpy.params), "tiles_x": 1, "tiles_y": 1}, "seed": bumpy.seed}
    _assert_robots_stand(make_env(4, terrain_override=one_copy, action_mode="position"))


def test_steps_are_level_blocks_of_random_height_within_the_maximum():
    t = make_terrain("steps", {"max_height": 0.04, "step_size": 0.3, "size": 6.0, "grid": 0.02}, seed=3)
    h = t.heights.astype(np.float64)
    assert h.shape == (301, 301) and 0.0 <= h.min() and h.max() <= 0.04 and t.cell_size == pytest.approx(0.02)
    # within a block (15 grid points of 0.02 m) the ground is level; from block to block it steps
    assert np.all(h[:15, :15] == h[0, 0]) and np.all(h[15:30, :15] == h[15, 0])
    columns = h[0, ::15][:20]
    assert np.count_nonzero(np.diff(columns)) >= 18 and np.abs(np.diff(columns)).max() > 0.01
    with pytest.raises(ConfigError, match="0 < grid < step_size"):
        make_terrain("steps", {"grid": 0.5, "step_size": 0.3})


def test_a_slope_rises_along_x_by_its_angle_everywhere_and_goes_on_across_its_copies():
    t = make_terrain("slope", {"angle": 10.0, "size": 4.0, "resolution": 41, "tiles_x": 3, "tiles_y": 3})
    x = np.linspace(-5.9, 5.9, 50)
    for y in (-5.0, 0.0, 3.3):
        rise = np.diff(t.height_at(x, np.full_like(x, y))) / np.diff(x)
        np.testing.assert_allclose(rise, np.tan(np.radians(10.0)), rtol=1e-4)
    assert t.size_x == 12.0 and t.size_y == 12.0 and t.spawn_box[0] <= -5.0  # spawned at the bottom, facing uphill
    with pytest.raises(ConfigError, match="angle must be within \\[-30, 30\\] degrees"):
        make_terrain("slope", {"angle": 45.0})


def test_robots_rest_on_steps_and_on_the_slope():
    steps = {"name": "steps", "params": {"max_height": 0.04, "size": 6.0, "grid": 0.02}, "seed": 1}
    # the default pose is rigid: on blocks of different heights it may rest on a tripod of three feet
    _assert_robots_stand(make_env(4, terrain_override=steps, action_mode="position"), feet=3)
    slope = {"name": "slope", "params": {"angle": 10.0, "size": 6.0, "resolution": 61}}
    _assert_robots_stand(make_env(4, terrain_override=slope, action_mode="position"))
