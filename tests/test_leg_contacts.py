"""Closed-form leg contacts with a height field (env.solver.leg_contacts=closed_form) against Newton's pipeline."""

from pathlib import Path

import newton
import numpy as np
import pytest
import torch
import warp as wp
from scipy.spatial.transform import Rotation

from hexnewton.config import load_config
from hexnewton.errors import ConfigError
from hexnewton.sim import kernels
from hexnewton.sim import leg_contact_kernels as lk
from hexnewton.sim.env import HexapodEnv


@wp.kernel
def _closest_points_kernel(
    points: wp.array[wp.vec3],
    tris: wp.array2d[wp.vec3],
    segs: wp.array2d[wp.vec3],
    on_triangle: wp.array[wp.vec3],
    segment_params: wp.array[wp.vec2],
):
    i = wp.tid()
    on_triangle[i] = lk.closest_point_on_triangle(points[i], tris[i, 0], tris[i, 1], tris[i, 2])
    segment_params[i] = kernels.closest_segment_parameters(segs[i, 0], segs[i, 1], segs[i, 2], segs[i, 3])


def test_closest_points_are_no_farther_than_any_sampled_point():
    rng = np.random.default_rng(0)
    n = 200
    points = rng.normal(size=(n, 3)).astype(np.float32)
    tris = rng.normal(size=(n, 3, 3)).astype(np.float32)
    segs = rng.normal(size=(n, 4, 3)).astype(np.float32)
    on_triangle = wp.zeros(n, dtype=wp.vec3)
    params = wp.zeros(n, dtype=wp.vec2)
    wp.launch(
        _closest_points_kernel,
        dim=n,
        inputs=[
            wp.array(points, dtype=wp.vec3),
            wp.array(tris, dtype=wp.vec3),
            wp.array(segs, dtype=wp.vec3),
            on_triangle,
            params,
        ],
    )
    q, st = on_triangle.numpy(), params.numpy()
    # barycentric samples of each triangle, parameter grids of each segment pair
    u, v = np.meshgrid(np.linspace(0, 1, 41), np.linspace(0, 1, 41))
    keep = u + v <= 1
    bary = np.stack([1 - u[keep] - v[keep], u[keep], v[keep]], 1)
    s, t = (g.ravel() for g in np.meshgrid(np.linspace(0, 1, 101), np.linspace(0, 1, 101)))
    for i in range(n):
        samples = bary @ tris[i]
        assert np.linalg.norm(q[i] - points[i]) <= np.linalg.norm(samples - points[i], axis=1).min() + 1e-5
        assert 0 <= st[i, 0] <= 1 and 0 <= st[i, 1] <= 1
        p0, p1, q0, q1 = segs[i]
        best = np.linalg.norm((p0 + np.outer(s, p1 - p0)) - (q0 + np.outer(t, q1 - q0)), axis=1).min()
        found = np.linalg.norm((p0 + st[i, 0] * (p1 - p0)) - (q0 + st[i, 1] * (q1 - q0)))
        assert found <= best + 1e-5


def _deepest_per_shape(env) -> dict[int, tuple[float, np.ndarray]]:
    """Each robot shape's deepest contact with the ground: separation of the surfaces [m] and normal."""
    c, m = env.newton_contacts, env.model
    n = int(c.rigid_contact_count.numpy()[0])
    body_q, shape_body = env.state_0.body_q.numpy(), m.shape_body.numpy()
    deepest = {}
    for i in range(n):
        shape0, shape = int(c.rigid_contact_shape0.numpy()[i]), int(c.rigid_contact_shape1.numpy()[i])
        if shape0 < 0:
            continue  # an empty slot
        pose = body_q[shape_body[shape]]
        core = Rotation.from_quat(pose[3:]).apply(c.rigid_contact_point1.numpy()[i]) + pose[:3]
        normal = c.rigid_contact_normal.numpy()[i]
        separation = float(
            np.dot(core - c.rigid_contact_point0.numpy()[i], normal)
            - c.rigid_contact_margin0.numpy()[i]
            - c.rigid_contact_margin1.numpy()[i]
        )
        if shape not in deepest or separation < deepest[shape][0]:
            deepest[shape] = (separation, normal)
    return deepest


def test_closed_form_leg_contacts_match_newtons_deepest_contact_per_shape():
    overrides = ["task=hexapod_rough", "env.action_mode=position"]
    newton_cfg = load_config(overrides + ["env.solver.leg_contacts=newton"])
    newton_env = HexapodEnv(newton_cfg.env, num_envs=4, device="cpu", seed=0)
    own_cfg = load_config(overrides + ["env.solver.leg_contacts=closed_form"])
    own_env = HexapodEnv(own_cfg.env, num_envs=4, device="cpu", seed=0)
    # SolverMuJoCo leaves a shape without the collision flag out of its MuJoCo model and then converts that shape's
    # contacts with no geom: the leg shapes leave Newton's pipeline by collision group 0 and keep their geoms
    legs = own_env.leg_contacts.leg_shapes.numpy()
    assert np.all(own_env.solver.newton_shape_to_mjc_geom.numpy()[legs] >= 0)
    assert np.all(own_env.model.shape_collision_group.numpy()[legs] == 0)
    rng = np.random.default_rng(0)
    compared = 0
    for step in range(30):
        newton_env.step(torch.tensor(rng.uniform(-1, 1, (4, 18)), dtype=torch.float32))
        if step % 5 != 4:
            continue
        own_env.state_0.body_q.assign(newton_env.state_0.body_q)
        for env in (newton_env, own_env):
            env.collision_pipeline.collide(env.state_0, env.newton_contacts)
        own_env.leg_contacts.write(own_env.state_0, own_env.newton_contacts)
        theirs, ours = _deepest_per_shape(newton_env), _deepest_per_shape(own_env)
        assert set(ours) == set(theirs), "the same shapes touch the ground"
        for shape, (separation, normal) in theirs.items():
            assert ours[shape][0] == pytest.approx(separation, abs=1e-4)
            assert np.dot(ours[shape][1], normal) > np.cos(np.radians(1.0))
        compared += len(theirs)
    assert compared > 50, "the random targets put legs on the ground"
    # the legs' contacts are all ours: Newton's pipeline wrote none for a sphere or capsule
    first_leg_slot = int(own_env.leg_contacts.first_slot.numpy()[0])
    written_by_newton = own_env.newton_contacts.rigid_contact_shape1.numpy()[:first_leg_slot]
    kinds = own_env.model.shape_type.numpy()[written_by_newton]
    assert not np.isin(kinds, [int(newton.GeoType.SPHERE), int(newton.GeoType.CAPSULE)]).any()


def test_a_rough_trained_controller_walks_on_closed_form_leg_contacts():
    """The study's decentralized_s0 trained on rough_010 (Newton's contacts) walks 80 steps from the evaluation's starts
    on the closed-form contacts without falling, forwards (with shapes left out of MuJoCo's model it flipped)."""
    from hexnewton.evaluation.episodes import evaluation_config, load_policy, run_episodes

    checkpoint = Path(__file__).resolve().parents[1] / "results/study/train/rough_010/decentralized_s0/model_157.pt"
    cfg = evaluation_config(checkpoint, "rough_010", 4, "cpu", overrides={"env.solver.leg_contacts": "closed_form"})
    env, _, policy = load_policy(checkpoint, cfg)
    results, _ = run_episodes(env, policy, max_steps=80, progress_every=10**9)
    assert list(results["end_reason"]) == ["time_out"] * 4, results["end_reason"]
    assert np.all(results["distance"] > 0.5), results["distance"]


def test_on_a_flat_height_field_the_legs_contacts_are_the_planes():
    """A height field 1 micrometre high, walked by a flat-trained controller: every closed-form contact pushes straight
    up and none reports a leg sunk deeper than 2 cm (a capsule whose axis dips under the surface must not take contacts
    from its neighbouring triangles' edges: such contacts were 80-110 mm deep and sideways: 10 % less walk)."""
    from hexnewton.evaluation.episodes import evaluation_config, load_policy

    checkpoint = Path(__file__).resolve().parents[1] / "results/study/train/flat/decentralized_s0/model_157.pt"
    cfg = evaluation_config(
        checkpoint,
        "rough_010",
        2,
        "cpu",
        overrides={"env.solver.leg_contacts": "closed_form", "env.terrain.params.max_height": 1e-6},
    )
    env, _, policy = load_policy(checkpoint, cfg)
    obs, seen = env.reset(), 0
    for _ in range(60):
        with torch.no_grad():
            obs, _, _, _ = env.step(policy(obs))
        deepest = _deepest_per_shape(env)
        for separation, normal in deepest.values():
            assert normal[2] > np.cos(np.radians(1.0)) and separation > -0.02, (separation, normal)
        seen += len(deepest)
    assert seen > 100, "the legs touched the ground"


def test_unknown_leg_contacts_is_refused():
    with pytest.raises(ConfigError, match=r"env.solver.leg_contacts 'gjk'; accepted: \['newton', 'closed_form'\]"):
        load_config(["task=hexapod_rough", "env.solver.leg_contacts=gjk"])


def test_a_leg_just_past_the_maps_edge_and_below_its_height_is_not_inside_the_ground():
    """Past a height map's edge there is no ground under the surface: a robot falling past the edge with a foot 1 cm
    beyond it and 5 cm below the edge's height gets no contact pushing it up (it got one 6 cm deep, which threw robots
    that walked off the paper profile's map metres into the air); beside the map's side wall a leg inside it is pushed
    out sideways."""
    small_map = "{max_height: 0.05, roughness: 0.5, size: 4.0, resolution: 65, tiles_x: 1, tiles_y: 1}"
    settings = ["env.settle_time=0.2", f"env.terrain.params={small_map}", "env.spawn_point=[-1.5,0]"]
    cfg = load_config(["task=hexapod_rough_paper", *settings])
    env = HexapodEnv(cfg.env, 1, device="cpu", seed=0)
    edge_x = 0.5 * env.terrain.size_x
    pose, _ = env.root_state()
    rear = int(np.argmin(env.foot_positions()[0, :, 0]))
    pose[0, 0] += edge_x + 0.01 - env.foot_positions()[0, rear, 0]
    env.refresh()
    foot = env.foot_positions()[0, rear]
    edge_height = float(env.terrain_height(np.array([edge_x - 1e-3]), np.array([foot[1]]))[0])
    pose[0, 2] += edge_height - 0.05 - foot[2]
    env.refresh()
    assert env.foot_positions()[0, :, 0].min() == pytest.approx(edge_x + 0.01, abs=1e-4)

    def leg_contacts_at(env):
        env.collision_pipeline.collide(env.state_0, env.newton_contacts)
        env.leg_contacts.write(env.state_0, env.newton_contacts)
        return _deepest_per_shape(env)

    assert all(separation > -1e-3 for separation, _ in leg_contacts_at(env).values())
    # the map is a solid block: the same foot 1 cm inside its side wall and 5 cm below its surface goes out through
    # the wall (along +x), and 10 cm inside, deeper from the wall than from the surface, up through the surface
    pose[0, 0] -= 0.02
    env.refresh()
    contacts = leg_contacts_at(env).values()
    assert any(normal[0] > 0.99 and separation < -0.005 for separation, normal in contacts)
    assert not any(normal[2] > 0.5 and separation < -0.02 for separation, normal in contacts)
    pose[0, 0] -= 0.09
    env.refresh()
    assert any(normal[2] > 0.9 and separation < -0.03 for separation, normal in leg_contacts_at(env).values())


def _tilted_and_lowered(body_q: np.ndarray, bodies: int, rotations: Rotation, drop: np.ndarray) -> np.ndarray:
    """Every world's robot turned by its rotation about its base and moved down by ``drop`` [m]."""
    out = body_q.copy()
    for world, rotation in enumerate(rotations):
        rows = slice(world * bodies, (world + 1) * bodies)
        base = body_q[world * bodies, :3]
        out[rows, :3] = rotation.apply(body_q[rows, :3] - base) + base - [0.0, 0.0, drop[world]]
        out[rows, 3:] = (rotation * Rotation.from_quat(body_q[rows, 3:])).as_quat()
    return out


def test_closed_form_box_contacts_match_newtons_deepest_contact_of_the_body():
    """The body's box, tilted up to 30 degrees and lowered onto the 0.10 m map step by step: wherever Newton's
    pipeline finds it within 40 mm of the ground, the corners-and-grid-points kernel finds the same deepest
    separation within 0.5 mm and normal within 3 degrees; and where Newton's finds no contact, the kernel finds none
    within its contact range (it does find deeper ones, which Newton's prisms stop seeing)."""
    overrides = ["task=hexapod_rough", "env.action_mode=position"]
    worlds = 6
    newton_cfg = load_config(overrides + ["env.solver.box_contacts=newton"])
    newton_env = HexapodEnv(newton_cfg.env, num_envs=worlds, device="cpu", seed=0)
    own_cfg = load_config(overrides + ["env.solver.box_contacts=closed_form"])
    own_env = HexapodEnv(own_cfg.env, num_envs=worlds, device="cpu", seed=0)
    boxes = own_env.box_contacts.shapes.numpy()
    assert len(boxes) == worlds and np.all(own_env.model.shape_collision_group.numpy()[boxes] == 0)
    assert np.all(own_env.solver.newton_shape_to_mjc_geom.numpy()[boxes] >= 0)
    bodies = newton_env.model.body_count // worlds
    rng = np.random.default_rng(1)
    start = newton_env.state_0.body_q.numpy().copy()  # (a view of the simulator's array on the CPU)
    contacts = own_env.box_contacts
    heights = contacts.heights.numpy()
    cols = np.rint((start[::bodies, 0] + contacts.hx) / (2 * contacts.hx) * (heights.shape[1] - 1)).astype(int)
    rows = np.rint((start[::bodies, 1] + contacts.hy) / (2 * contacts.hy) * (heights.shape[0] - 1)).astype(int)
    ground = heights[rows, cols]  # [m] the map under each base
    # [m] how far down each base goes to bring the box's underside to the ground there (untilted)
    to_ground = start[::bodies, 2] - float(own_env.model.shape_scale.numpy()[boxes[0]][2]) - ground
    compared = 0
    for trial in range(3):
        rotations = Rotation.from_rotvec(rng.normal(size=(worlds, 3)) * np.radians(12.0))
        for drop in np.arange(-0.02, 0.04, 0.004):
            body_q = _tilted_and_lowered(start, bodies, rotations, to_ground + drop)
            for env in (newton_env, own_env):
                env.state_0.body_q.assign(body_q)
                env.collision_pipeline.collide(env.state_0, env.newton_contacts)
            own_env.leg_contacts.write(own_env.state_0, own_env.newton_contacts)
            own_env.box_contacts.write(own_env.state_0, own_env.newton_contacts)
            theirs, ours = _deepest_per_shape(newton_env), _deepest_per_shape(own_env)
            for box in map(int, boxes):
                if box in theirs and theirs[box][0] > -0.04:
                    assert box in ours
                    assert ours[box][0] == pytest.approx(theirs[box][0], abs=5e-4)
                    assert np.dot(ours[box][1], theirs[box][1]) > np.cos(np.radians(3.0))
                    compared += 1
                elif box not in theirs:
                    assert box not in ours or ours[box][0] < -0.04
    assert compared > 40, "the lowered boxes touch the map"


def test_beyond_the_maps_edge_the_closed_form_box_meets_the_catch_plane_as_newtons_does():
    """The paper profile's map has nothing beyond its edge but a catch plane below it: a robot moved 1 m past the
    edge, tilted and lowered until its box reaches into the plane, gets its deepest box contact against the catch
    plane as Newton's pipeline finds it (separation within 0.1 mm, normal straight up)."""
    worlds = 3
    newton_env = HexapodEnv(
        load_config(["task=hexapod_rough_paper", "env.solver.box_contacts=newton"]).env, worlds, device="cpu", seed=0
    )
    own_env = HexapodEnv(load_config(["task=hexapod_rough_paper"]).env, worlds, device="cpu", seed=0)
    contacts = own_env.box_contacts
    assert contacts.catch_shape >= 0, "the paper map has a catch plane"
    boxes = contacts.shapes.numpy()
    bodies = newton_env.model.body_count // worlds
    start = newton_env.state_0.body_q.numpy().copy()
    start[:, 0] += contacts.hx + 1.0 - start[::bodies, 0].repeat(bodies)  # every base 1 m beyond the +x edge
    half_z = float(own_env.model.shape_scale.numpy()[boxes[0]][2])
    rotations = Rotation.from_rotvec(np.random.default_rng(2).normal(size=(worlds, 3)) * np.radians(8.0))
    compared = 0
    for below in (0.002, 0.006, 0.012):
        drop = start[::bodies, 2] - half_z - contacts.catch_height + below
        body_q = _tilted_and_lowered(start, bodies, rotations, drop)
        for env in (newton_env, own_env):
            env.state_0.body_q.assign(body_q)
            env.collision_pipeline.collide(env.state_0, env.newton_contacts)
        own_env.box_contacts.write(own_env.state_0, own_env.newton_contacts)
        theirs, ours = _deepest_per_shape(newton_env), _deepest_per_shape(own_env)
        for box in map(int, boxes):
            assert box in theirs and box in ours
            assert ours[box][0] == pytest.approx(theirs[box][0], abs=1e-4)
            assert ours[box][0] < -below + 1e-3, "a tilted box reaches deeper than its centre"
            np.testing.assert_allclose(ours[box][1], [0, 0, 1], atol=1e-6)
            compared += 1
    assert compared == 3 * worlds
