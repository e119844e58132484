"""The simulated scene: ``num_envs`` hexapods from the URDF, each in its own Newton world, on one shared terrain,
with MuJoCo Warp's solver and the contact pipeline that finds their contacts (:func:`build_scene`). The env
(``hexnewton.sim.env.HexapodEnv``) builds it once and steps it."""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco_warp
import newton
import warp as wp

from hexnewton.config import EnvCfg, check_height_field_colliders, check_leg_contacts
from hexnewton.robot import JOINT_NAMES, resolve_urdf, validate_urdf
from hexnewton.sim import box_contact_kernels as bk
from hexnewton.sim import leg_contact_kernels as lk
from hexnewton.sim.leg_contacts import (
    BoxHeightFieldContacts,
    LegHeightFieldContacts,
    take_box_shapes,
    take_leg_shapes,
)
from hexnewton.sim.terrains import Terrain

_Overflow = mujoco_warp.OverflowType
CAPACITY_OVERFLOW_BITS = int(
    _Overflow.NEFC
    | _Overflow.NJMAX_NNZ
    | _Overflow.BROADPHASE
    | _Overflow.NARROWPHASE
    | _Overflow.CCD
    | _Overflow.HFIELD
    | _Overflow.NVMAX
    | _Overflow.EPA_HORIZON
)
"""MuJoCo Warp overflow flags that mean dropped contacts or constraints (not solver iteration limits)."""
SOLVER_LIMIT_BITS = int(_Overflow.ITERATIONS | _Overflow.LS_ITERATIONS)
"""MuJoCo Warp overflow flags of a step that hit the solver's iteration limits: normal, not warned about."""

MIN_CONTACT_POOL = 256
"""Contacts the shared pool holds at least under the default sizing. Many worlds share one pool, so one world's peak
borrows the others' room; a lone world (play.py, a single-env evaluation) has only its own: one world alone under
random position targets on rough_015 peaked at 51 contacts against its 50 (CPU, a 0.01 m contact gap per
shape; 41 with a 0.005 m gap)."""

SORTED_CONTACTS_MAX_TRIANGLE_PAIRS = (1 << 20) - 1
"""Triangle pairs Newton 1.8's pipeline can sort (``deterministic=True``): it packs a contact's buffer index into 20
bits and refuses a larger buffer."""

SORTED_CONTACTS_MIN_TRIANGLE_PAIRS_PER_WORLD = 128
"""Triangle pairs per world that a sorted pipeline keeps at least: above the 110 one world used at most and the 91
per world that 64 used at most (random position targets on rough_015, the CPU). The pool is shared, so
beyond 2047 worlds a sorted pipeline holds SORTED_CONTACTS_MAX_TRIANGLE_PAIRS in all and fewer than
NEWTON_TRIANGLE_PAIRS_PER_WORLD each; an overflow is recorded (``contacts_overflowed``), not silent."""

SORTED_CONTACTS_MAX_ENVS = SORTED_CONTACTS_MAX_TRIANGLE_PAIRS // SORTED_CONTACTS_MIN_TRIANGLE_PAIRS_PER_WORLD
"""Most envs a simulator with sorted contacts (``env.solver.sorted_contacts``) takes on a height field: 8191."""

NEWTON_MIN_TRIANGLE_PAIRS = 1_000_000
"""Triangle pairs Newton's pipeline holds at least (its own estimate never goes below this)."""

NEWTON_TRIANGLE_PAIRS_PER_WORLD = 512
"""Height-field cells (triangle pairs) Newton's pipeline may test against one robot's shapes in a step. Measured on
the CPU (200 steps of random position targets on rough_015): at most 110 in one world, 91 per world over
64. Newton's own estimate, 128 for each of the 19 shapes that meet the ground, would take 5.7 GiB at the study's 30720
worlds, this 1.0 GiB; an overflow is printed by Newton ("Triangle pair buffer overflowed")."""

CATCH_PLANE_DEPTH = 1.0
"""[m] How far below a height map's lowest point the catch plane of ``env.off_terrain=no_progress`` lies: a robot that
walks off the map falls onto it (at about 4.4 m/s, well inside the velocity guard) instead of falling for ever."""


def contact_pipeline(contacts: str, terrain: Terrain) -> str:
    """Who finds the contacts: ``mujoco`` (MuJoCo Warp's collision detection) or ``newton`` (Newton's
    :class:`newton.CollisionPipeline`, whose contacts the solver takes as given). ``auto`` picks MuJoCo Warp's on a
    plane and Newton's on a height field: MuJoCo Warp 3.17 collides a robot with a height field through one prism
    per triangle, and on a height field only 1 mm high most of its leg-capsule contacts came out sideways and up to
    79 mm deep (measured on the CPU: the flat controller ``decentralized_s0`` of ``results/study``
    walked 1.0 m in an episode there, 30 m on the plane); with Newton's contacts it walked 29.6 m (README,
    "Contacts on height fields")."""
    if contacts == "auto":
        return "mujoco" if terrain.is_plane else "newton"
    return contacts


def build_robot_builder(env_cfg: EnvCfg, height: float = 0.3, contact_gap: float | None = None) -> newton.ModelBuilder:
    """One hexapod from the URDF, with armature and the actuation of ``env_cfg.action_mode``; its base
    starts ``height`` [m] above the origin (clear of the terrain, so the initial contact set is small).
    ``contact_gap`` [m], if given, is each shape's contact gap for Newton's collision pipeline (a pair reports a
    contact within the sum of its two shapes' gaps)."""
    urdf = resolve_urdf(env_cfg.urdf)
    joints = validate_urdf(urdf)
    builder = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(builder)
    builder.default_joint_cfg.armature = env_cfg.armature
    builder.default_shape_cfg.mu = 1.0
    if contact_gap is not None:
        builder.rigid_gap = contact_gap
    builder.add_urdf(
        str(urdf),
        xform=wp.transform((0.0, 0.0, height), wp.quat_identity()),
        floating=True,
        enable_self_collisions=False,
    )
    labels = [label.split("/")[-1] for label in builder.joint_label]
    for name in JOINT_NAMES:
        dof = builder.joint_qd_start[labels.index(name)]
        if env_cfg.action_mode == "position":
            builder.joint_target_mode[dof] = int(newton.JointTargetMode.POSITION)
            builder.joint_target_ke[dof] = env_cfg.position_kp
            builder.joint_target_kd[dof] = env_cfg.position_kd
        else:
            builder.joint_target_mode[dof] = int(newton.JointTargetMode.EFFORT)
            builder.joint_target_ke[dof] = 0.0
            builder.joint_target_kd[dof] = 0.0
        builder.joint_effort_limit[dof] = min(joints[name].effort, env_cfg.torque_limit)
    return builder


def keep_height_field_colliders(robot: newton.ModelBuilder, which: str) -> None:
    """``which`` (``env.solver.height_field_colliders``): ``all`` keeps every collision shape of the URDF;
    ``feet_and_body`` turns off the leg capsules' collisions (femur and tibia), so that only the foot spheres and the
    body box touch a height field. The robot collides with nothing else in Newton's pipeline (self-collision is off and
    each robot has its own world); the legs' self-collisions are found by ``hexnewton.sim.kernels.self_collision``."""
    check_height_field_colliders(which)
    if which == "all":
        return
    collide = int(newton.ShapeFlags.COLLIDE_SHAPES)
    for shape, kind in enumerate(robot.shape_type):
        if kind == int(newton.GeoType.CAPSULE):
            robot.shape_flags[shape] &= ~collide


def add_terrain(
    scene: newton.ModelBuilder, terrain: Terrain, contact_gap: float | None = None, friction: float = 1.0
) -> None:
    """The ground: a plane, or the terrain's height field (the scene's last shape), of the given friction."""
    cfg = newton.ModelBuilder.ShapeConfig(mu=friction, gap=contact_gap)
    if terrain.is_plane:
        scene.add_ground_plane(cfg=cfg)
        return
    rows, cols = terrain.heights.shape
    lo, hi = float(terrain.heights.min()), float(terrain.heights.max())
    field = newton.Heightfield(
        data=terrain.heights,
        nrow=rows,
        ncol=cols,
        hx=terrain.size_x / 2,
        hy=terrain.size_y / 2,
        min_z=lo,
        max_z=hi if hi > lo else lo + 1e-3,
    )
    scene.add_shape_heightfield(heightfield=field, cfg=cfg)


@dataclass
class Scene:
    """What :func:`build_scene` builds: the finalized model, its solver, Newton's collision pipeline and contacts
    (None where MuJoCo Warp finds the contacts), the closed-form leg and box contacts (None unless they are used), and
    the builder of one robot (its shapes and labels, in the order of every world's)."""

    model: newton.Model
    solver: newton.solvers.SolverMuJoCo
    collision_pipeline: newton.CollisionPipeline | None
    newton_contacts: newton.Contacts | None
    leg_contacts: LegHeightFieldContacts | None
    box_contacts: BoxHeightFieldContacts | None
    robot: newton.ModelBuilder


def build_scene(cfg: EnvCfg, terrain: Terrain, num_envs: int, device: str, pipeline: str) -> Scene:
    """``num_envs`` robots of ``cfg`` on ``terrain``, on Warp ``device``, their contacts found by ``pipeline``
    (:func:`contact_pipeline`); the contact and constraint buffers sized to the robot (below)."""
    terrain_top = 0.0 if terrain.is_plane else float(terrain.heights.max())
    # each shape's contact gap for Newton's pipeline; MuJoCo Warp's contacts keep the builder's default
    gap = cfg.solver.contact_gap if pipeline == "newton" else None
    robot = build_robot_builder(cfg, height=terrain_top + 0.3, contact_gap=gap)
    leg_shapes, box_shapes = None, None
    if pipeline == "newton":
        keep_height_field_colliders(robot, cfg.solver.height_field_colliders)
        check_leg_contacts(cfg.solver.leg_contacts)
        check_leg_contacts(cfg.solver.box_contacts, "box_contacts")
        if cfg.solver.leg_contacts == "closed_form":
            leg_shapes = take_leg_shapes(robot)
        if cfg.solver.box_contacts == "closed_form":
            box_shapes = take_box_shapes(robot)
    legs, boxes = len(leg_shapes[0]) if leg_shapes else 0, len(box_shapes or [])  # shapes found in closed form
    reserved = lk.SLOTS_PER_SHAPE * legs + bk.SLOTS_PER_BOX * boxes  # contact slots a world reserves every step
    scene = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(scene)
    scene.replicate(robot, num_envs)
    if cfg.off_terrain == "no_progress" and not terrain.is_plane:
        catch = newton.ModelBuilder.ShapeConfig(mu=1.0, gap=gap)
        scene.add_ground_plane(height=float(terrain.heights.min()) - CATCH_PLANE_DEPTH, cfg=catch)
    add_terrain(scene, terrain, contact_gap=gap, friction=cfg.terrain.friction)
    model = scene.finalize(device=device)
    # Capacity per world. Contacts come from one pool over all worlds, constraint rows per world. Measured on the
    # CPU (64 envs, random torques and the trained flat controllers of results/study, on flat and rough_015):
    # 38 contact candidates per world on flat (every step; MuJoCo generates plane contacts within the broadphase
    # margin and makes constraints of few), <= 6.1 on height fields with MuJoCo Warp's contacts, <= 75 constraint
    # rows; on height fields Newton's pipeline (16 envs on rough_010, random position targets, CPU) found up
    # to 38 per world within 2 x env.solver.contact_gap (0.01 m each), and none overflowed among 300 walking envs.
    # Oversized buffers cost time in every step (kernels loop over them): sized 4 x shapes contacts and 6 x contacts
    # rows, the 64-env CPU benchmark ran at 842 env-steps/s, sized as here at 1074-1123 (this repository's 2-core CPU,
    # 2026-12-12). Overflow is never silent (warn_if_overflowed).
    # By default a few worlds get a bigger share each so that the pool never holds fewer than MIN_CONTACT_POOL;
    # constraint rows stay sized from the per-world figure.
    # The pool holds the reserved slots and twice the shapes left to Newton's pipeline, at least the shapes' share:
    # the closed-form box contacts reserve more than that share (the reference robot's 18 leg shapes and its box: 48
    # slots against 38); the constraint rows stay sized from the shapes' share.
    nconmax_per_world = cfg.solver.nconmax or 2 * robot.shape_count
    pool_per_world = max(nconmax_per_world, reserved + 2 * (robot.shape_count - legs - boxes))
    nconmax = cfg.solver.nconmax or max(pool_per_world, math.ceil(MIN_CONTACT_POOL / num_envs))
    njmax = cfg.solver.njmax or 4 * nconmax_per_world + 2 * len(JOINT_NAMES)
    # A sparse constraint Jacobian's nonzeros per world: MuJoCo Warp sizes them from the collision pairs its model
    # knows, which leaves out the contacts this project finds in closed form (their shapes collide with nothing in
    # the MuJoCo model) and then drops those contacts' rows without a word; sized for every row touching every dof.
    njmax_nnz = njmax * robot.joint_dof_count
    solver = newton.solvers.SolverMuJoCo(
        model,
        use_mujoco_contacts=pipeline == "mujoco",
        solver=cfg.solver.solver,
        integrator=cfg.solver.integrator,
        cone=cfg.solver.cone,
        iterations=cfg.solver.iterations,
        ls_iterations=cfg.solver.ls_iterations,
        jacobian=cfg.solver.jacobian,
        nconmax=nconmax,
        njmax=njmax,
        njmax_nnz=njmax_nnz,
        deterministic=wp.DeterministicMode.RUN_TO_RUN if cfg.solver.deterministic and device != "cpu" else None,
    )
    # hitting the solver's iteration limit in a step is normal under random actions; don't print it
    opt = solver.mjw_model.opt
    opt.warn_overflow = int(opt.warn_overflow) & ~SOLVER_LIMIT_BITS
    collision_pipeline, newton_contacts = None, None
    if pipeline == "newton":  # as many contacts in all as the solver takes
        triangle_pairs = max(NEWTON_TRIANGLE_PAIRS_PER_WORLD * num_envs, NEWTON_MIN_TRIANGLE_PAIRS)
        if cfg.solver.sorted_contacts:
            triangle_pairs = min(triangle_pairs, SORTED_CONTACTS_MAX_TRIANGLE_PAIRS)
        collision_pipeline = newton.CollisionPipeline(
            model,
            rigid_contact_max=nconmax * num_envs,
            max_triangle_pairs=triangle_pairs,
            deterministic=cfg.solver.sorted_contacts,
            reduce_contacts=cfg.solver.reduce_contacts,
        )
        newton_contacts = collision_pipeline.contacts()
    leg_contacts = None
    if leg_shapes is not None:
        leg_contacts = LegHeightFieldContacts(
            model,
            num_envs,
            robot.shape_count,
            *leg_shapes,
            terrain.heights,
            terrain.size_x,
            terrain.size_y,
        )
    box_contacts = None
    if box_shapes:
        box_contacts = BoxHeightFieldContacts(
            model, num_envs, robot.shape_count, box_shapes, terrain.heights, terrain.size_x, terrain.size_y
        )
    return Scene(model, solver, collision_pipeline, newton_contacts, leg_contacts, box_contacts, robot)
