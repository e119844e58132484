"""Where the robot's parts are in one world of a model built by ``hexnewton.sim.scene.build_robot_builder``, and the
kernels' view of them (:class:`hexnewton.sim.kernels.RobotGeometry`, :class:`hexnewton.sim.kernels.TerrainSampler`,
the reward terms' weights): shared by the MuJoCo Warp environment and the differentiable robot, so both observe and
reward the robot alike."""

from __future__ import annotations

from dataclasses import dataclass

import newton
import numpy as np
import torch
import warp as wp

from hexnewton.errors import ConfigError
from hexnewton.robot import JOINT_NAMES, LEG_NAMES, LINK_NAMES, NEIGHBOUR_RING, joint_command_signs
from hexnewton.sim import kernels
from hexnewton.sim.terrains import Terrain


@dataclass
class RobotIndex:
    """The robot's joints, segments and collision shapes in one world, and the kernels' geometry of them."""

    geometry: kernels.RobotGeometry
    joint_ids: list[int]  # the joints of JOINT_NAMES in one world's joints
    joint_coords: list[int]  # their coordinates in one world's joint_q
    joint_dofs: list[int]  # their degrees of freedom in one world's joint_qd
    segment_body: np.ndarray  # (6, 3) body index of each leg's coxa, femur and tibia link
    foot_offset: np.ndarray  # [m] the foot sphere's centre in the tibia link's frame
    foot_radius: float  # [m]
    joint_lower: np.ndarray  # [rad] JOINT_NAMES' ranges
    joint_upper: np.ndarray
    default_q: np.ndarray  # [rad] the default pose (zero, clipped to the ranges)
    stand_height: float  # [m] of the base above the lowest foot's bottom in the default pose


def robot_index(robot: newton.ModelBuilder, urdf: str) -> RobotIndex:
    """The :class:`RobotIndex` of the robot builder ``robot`` (its arrays on the current Warp device); ``urdf``
    names the robot in the error raised when it lacks the collision shapes the kernels read."""
    joint_labels = [label.split("/")[-1] for label in robot.joint_label]
    body_labels = [label.split("/")[-1] for label in robot.body_label]
    joint_ids = [joint_labels.index(name) for name in JOINT_NAMES]
    joint_coords = [robot.joint_q_start[j] for j in joint_ids]
    joint_dofs = [robot.joint_qd_start[j] for j in joint_ids]
    segment_body = np.array([body_labels.index(link) for link in LINK_NAMES], dtype=np.int32).reshape(6, 3)
    # collision shapes: foot = the sphere on each tibia link, capsules of femur and tibia, body box
    shape_type = np.asarray(robot.shape_type)
    shape_body = np.asarray(robot.shape_body)
    shape_scale = np.asarray(robot.shape_scale, dtype=np.float64)
    base = body_labels.index("base_link")

    def shapes(body: int, kind: int) -> list[int]:
        return [s for s in range(robot.shape_count) if shape_body[s] == body and shape_type[s] == kind]

    tibia = int(segment_body[0, 2])
    foot = shapes(tibia, int(newton.GeoType.SPHERE))
    tibia_caps = shapes(tibia, int(newton.GeoType.CAPSULE))
    femur_caps = shapes(int(segment_body[0, 1]), int(newton.GeoType.CAPSULE))
    box = shapes(base, int(newton.GeoType.BOX))
    if not (foot and tibia_caps and femur_caps and box):
        raise ConfigError(
            f"URDF '{urdf}' needs a sphere foot and a capsule on each tibia, a capsule on each femur "
            "and a box on the base"
        )
    foot_offset = np.array(robot.shape_transform[foot[0]][:3], dtype=np.float64)
    foot_radius = float(shape_scale[foot[0]][0])
    lower = np.array([robot.joint_limit_lower[d] for d in joint_dofs], dtype=np.float32)
    upper = np.array([robot.joint_limit_upper[d] for d in joint_dofs], dtype=np.float32)
    default_q = np.clip(np.zeros(len(JOINT_NAMES), dtype=np.float32), lower, upper)
    # standing height: the base above the lowest foot bottom in the default pose
    fk_state = default_pose_body_q(robot, joint_ids, default_q)
    foot_z = [transform_point(fk_state[segment_body[leg, 2]], foot_offset)[2] for leg in range(6)]
    stand_height = float(fk_state[base][2] - (min(foot_z) - foot_radius))
    pairs = sorted(
        {tuple(sorted((LEG_NAMES.index(a), LEG_NAMES.index(b)))) for a, ns in NEIGHBOUR_RING.items() for b in ns}
    )

    geo = kernels.RobotGeometry()
    geo.bodies_per_world = robot.body_count
    geo.coords_per_world = robot.joint_coord_count
    geo.dofs_per_world = robot.joint_dof_count
    geo.segment_body = wp.array(segment_body, dtype=int)
    geo.joint_coord = wp.array(joint_coords, dtype=int)
    geo.joint_dof = wp.array(joint_dofs, dtype=int)
    geo.command_sign = wp.array(joint_command_signs(), dtype=float)
    geo.joint_lower = wp.array(lower, dtype=float)
    geo.joint_upper = wp.array(upper, dtype=float)
    geo.default_q = wp.array(default_q, dtype=float)
    geo.leg_pairs = wp.array(np.array(pairs, dtype=np.int32), dtype=int)
    geo.foot_offset = wp.vec3(*foot_offset)
    geo.foot_radius = foot_radius
    geo.femur_radius = float(shape_scale[femur_caps[0]][0])
    geo.tibia_radius = float(shape_scale[tibia_caps[0]][0])
    geo.body_half_extents = wp.vec3(*[float(v) for v in shape_scale[box[0]][:3]])
    return RobotIndex(
        geo,
        joint_ids,
        joint_coords,
        joint_dofs,
        segment_body,
        foot_offset,
        foot_radius,
        lower,
        upper,
        default_q,
        stand_height,
    )


def terrain_sampler(terrain: Terrain | None = None) -> kernels.TerrainSampler:
    """The kernels' view of ``terrain`` (on the current Warp device); None: the plane z = 0."""
    sampler = kernels.TerrainSampler()
    heights = terrain.heights if terrain is not None else None
    sampler.heights = wp.array(heights if heights is not None else np.zeros((2, 2), np.float32), dtype=float)
    sampler.size_x = float(terrain.size_x or 1.0) if terrain is not None else 1.0
    sampler.size_y = float(terrain.size_y or 1.0) if terrain is not None else 1.0
    sampler.is_plane = int(terrain.is_plane) if terrain is not None else 1
    return sampler


def reward_weights(rewards: dict[str, float]) -> list[float]:
    """A task's ``env.rewards`` ({term: weight}) as the weight of every term of ``kernels.REWARD_TERMS``, in order (0
    for a term it leaves out); an unknown term is refused, naming the accepted ones."""
    unknown = [name for name in rewards if name not in kernels.REWARD_TERMS]
    if unknown:
        raise ConfigError(f"unknown reward terms {unknown}; accepted: {list(kernels.REWARD_TERMS)}")
    return [float(rewards.get(name, 0.0)) for name in kernels.REWARD_TERMS]


def default_pose_body_q(robot: newton.ModelBuilder, joint_ids: list[int], default_q: np.ndarray) -> np.ndarray:
    """(bodies, 7) body poses of one robot at the origin in the default pose (CPU forward kinematics)."""
    model = robot.finalize(device="cpu")
    q = model.joint_q.numpy()
    q[:7] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    for j, value in zip(joint_ids, default_q):
        q[robot.joint_q_start[j]] = value
    state = model.state()
    newton.eval_fk(model, wp.array(q, dtype=float, device="cpu"), model.joint_qd, state)
    return state.body_q.numpy()


def rotate_vectors(quat, v):
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``quat`` (..., 4) in Newton's (x, y, z, w) order: numpy arrays
    (in float64), or torch tensors (differentiable, in their dtype; ``v`` broadcast against ``quat``)."""
    if isinstance(quat, torch.Tensor):
        u, w = quat[..., :3], quat[..., 3:4]
        v = torch.as_tensor(v, dtype=quat.dtype, device=quat.device).expand_as(u)
        return v + 2.0 * w * torch.cross(u, v, dim=-1) + 2.0 * torch.cross(u, torch.cross(u, v, dim=-1), dim=-1)
    quat, v = np.asarray(quat, dtype=np.float64), np.asarray(v, dtype=np.float64)
    u, w = quat[..., :3], quat[..., 3:4]
    return v + 2.0 * w * np.cross(u, v) + 2.0 * np.cross(u, np.cross(u, v))


def transform_point(pose, point):
    """Apply Newton poses (..., 7: x, y, z, qx, qy, qz, qw) to a point (3,): numpy or torch, as rotate_vectors."""
    position = pose[..., :3] if isinstance(pose, torch.Tensor) else np.asarray(pose[..., :3], dtype=np.float64)
    return position + rotate_vectors(pose[..., 3:7], point)
