"""Write ``phantomx.urdf`` from the PhantomX MK-II facts (see README.md beside this file).

The URDF is committed; this script is how it was made, and ``tests/test_robot.py`` checks that the two
agree, so a change to a number here must be followed by ``python robots/phantomx/make_urdf.py``.

Frames: body x forward, y left, z up. Each leg hangs off a mount frame at its coxa position, yawed to the
leg's outward direction, so that in every leg frame x points away from the body. All joint angles are
zero in the standing pose: coxa straight out, femur horizontal, tibia vertical (foot straight down).

Two robots share that geometry and those conventions:

- ``phantomx.urdf`` (DESIGN): physically consistent masses and inertias for a 2.08 kg robot, joint ranges that keep
  the legs clear of each other and the body, joint damping for the servos' back-EMF.
- ``phantomx_reference.urdf`` (REFERENCE): the original study's robot (REFERENCE.md, "The original set-up"): 8.78 kg
  (a 1.0 kg body and 24 links of 0.3244 kg: two per coxa, one femur, one tibia per leg), its joint ranges mapped
  into these conventions (``reference_limits``), no joint damping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

# --- geometry [m], from REFERENCE.md ---------------------------------------------------------------
COXA_MOUNTS = {  # leg: (x, y, z, rest yaw [deg])
    "lf": (0.1248, 0.06164, 0.0011, 45.0),
    "lm": (0.0, 0.1034, 0.0011, 90.0),
    "lr": (-0.1248, 0.06164, 0.0011, 135.0),
    "rf": (0.1248, -0.06164, 0.0011, -45.0),
    "rm": (0.0, -0.1034, 0.0011, -90.0),
    "rr": (-0.1248, -0.06164, 0.0011, -135.0),
}
BODY_SIZE = (0.26, 0.20, 0.045)  # two 260 x 200 mm plates with the coxa servos between them
COXA_LENGTH = 0.054  # coxa axis to femur axis
FEMUR_OFFSET = (0.0645, -0.0145)  # femur axis to tibia axis: along the leg, down
TIBIA_LENGTH = 0.13  # tibia axis to the foot tip
FOOT_RADIUS = 0.012
FEMUR_RADIUS = 0.012
TIBIA_RADIUS = 0.009

# --- joints ------------------------------------------------------------------------------------------
EFFORT_LIMIT = 2.8  # [N·m], as the reference simulation allowed
VELOCITY_LIMIT = 5.65  # [rad/s]
SERVO_MASS = 0.0546  # [kg] Dynamixel AX-12A


@dataclass(frozen=True)
class RobotSpec:
    """What differs between the robots this script writes. Masses [kg], limits [rad], damping [N·m·s/rad]."""

    file: str
    robot_name: str
    body_mass: float
    coxa_mass: float
    femur_mass: float
    tibia_mass: float
    limits: dict
    joint_damping: float
    comment: str


# Back-EMF of the geared servo: stall torque / no-load speed of an AX-12A ≈ 1.5 / 6.2 ≈ 0.24 N·m·s/rad;
# the reference's 2.8 N·m / 5.65 rad/s gives 0.5. DESIGN takes 0.5 so that a saturated torque command settles
# near the reference's velocity limit.
# Limits. Coxa ±30° as in the reference. Femur: positive lifts the leg; -0.6 rad keeps the tibia joint above the
# body plane's underside when the leg pushes down, 1.2 rad is a high swing. Tibia: positive swings the foot outward;
# -0.9 rad stops the foot short of the body's side plates.
DESIGN = RobotSpec(
    file="phantomx.urdf",
    robot_name="phantomx_mk2",
    body_mass=0.68 + 6 * SERVO_MASS,  # plates, controller board, battery + the six coxa servos
    coxa_mass=SERVO_MASS + 0.020,  # femur servo + bracket
    femur_mass=SERVO_MASS + 0.020,  # tibia servo + bracket
    tibia_mass=0.030,  # plastic tibia and foot
    limits={"coxa": (-0.5236, 0.5236), "femur": (-0.6, 1.2), "tibia": (-0.9, 0.9)},
    joint_damping=0.5,
    comment="physically consistent masses and inertias (2.08 kg), joint ranges clear of self-collision",
)

REFERENCE_LINK_MASS = 0.3244  # [kg] every link of the original URDF
ORIGINAL_LIMITS = {"coxa": (-0.523599, 0.523599), "femur": (-1.3, -0.3), "tibia": (-2.0, -1.5)}
"""The original's joint ranges [rad] in its own conventions (REFERENCE.md: j_c1, j_thigh, j_tibia)."""


def reference_limits() -> dict:
    """The original's joint ranges in this project's conventions, found by forward kinematics of its joint frames
    (``tests/test_robot.py`` checks it): its coxa axis is this coxa axis; its thigh axis is this femur axis reversed,
    with the same zero (femur horizontal), so femur = -thigh; its tibia axis is this tibia axis, and at tibia 0 its
    tibia frame's z axis continues the femur outward, a quarter turn from this zero (tibia vertical), so
    tibia = original + pi/2. The original's link meshes are not in REFERENCE.md: the tibia taken along that z axis is
    the reading under which its range [-2.0, -1.5] puts the foot below and outside the femur joint (along its y axis the
    foot would end above the body or under the coxa)."""
    (c_lo, c_hi), (f_lo, f_hi), (t_lo, t_hi) = (ORIGINAL_LIMITS[k] for k in ("coxa", "femur", "tibia"))
    return {
        "coxa": (c_lo, c_hi),
        "femur": (-f_hi, -f_lo),
        "tibia": (round(t_lo + math.pi / 2, 6), round(t_hi + math.pi / 2, 6)),
    }


REFERENCE = RobotSpec(
    file="phantomx_reference.urdf",
    robot_name="phantomx_reference",
    body_mass=1.0,
    coxa_mass=2 * REFERENCE_LINK_MASS,  # the original's c1 and c2 links, joined by a fixed joint
    femur_mass=REFERENCE_LINK_MASS,
    tibia_mass=REFERENCE_LINK_MASS,
    limits=reference_limits(),
    joint_damping=0.0,
    comment=(
        "the original study's robot: 8.78 kg, its femur/tibia ranges (1.0 / 0.5 rad) mapped into this model's "
        "conventions, no joint damping; inertias are those of this model's shapes for those masses"
    ),
)
ROBOTS = (DESIGN, REFERENCE)


def box_inertia(m: float, sx: float, sy: float, sz: float) -> tuple[float, float, float]:
    return (m * (sy**2 + sz**2) / 12.0, m * (sx**2 + sz**2) / 12.0, m * (sx**2 + sy**2) / 12.0)


def rod_inertia(m: float, length: float, r: float, axis: str) -> tuple[float, float, float]:
    """Solid cylinder of length ``length`` along ``axis`` ('x' or 'z'), about its centre."""
    along = 0.5 * m * r**2
    across = m * (3 * r**2 + length**2) / 12.0
    return (along, across, across) if axis == "x" else (across, across, along)


def inertial(m: float, com: tuple[float, float, float], inertia: tuple[float, float, float]) -> str:
    ixx, iyy, izz = inertia
    return (
        f'    <inertial>\n      <origin xyz="{com[0]:.6g} {com[1]:.6g} {com[2]:.6g}" rpy="0 0 0"/>\n'
        f'      <mass value="{m:.6g}"/>\n'
        f'      <inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/>\n'
        "    </inertial>\n"
    )


def joint(name: str, parent: str, child: str, xyz, rpy, axis, limits, damping: float) -> str:
    lo, hi = limits
    return (
        f'  <joint name="{name}" type="revolute">\n'
        f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        f'    <origin xyz="{xyz[0]:.6g} {xyz[1]:.6g} {xyz[2]:.6g}" rpy="{rpy[0]:.6g} {rpy[1]:.6g} {rpy[2]:.6g}"/>\n'
        f'    <axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>\n'
        f'    <limit lower="{lo}" upper="{hi}" effort="{EFFORT_LIMIT}" velocity="{VELOCITY_LIMIT}"/>\n'
        f'    <dynamics damping="{damping}" friction="0.0"/>\n'
        "  </joint>\n"
    )


def leg(name: str, spec: RobotSpec) -> str:
    x, y, z, yaw = COXA_MOUNTS[name]
    fx, fz = FEMUR_OFFSET
    femur_len = math.hypot(fx, fz)
    femur_pitch = math.atan2(-fz, fx)  # rotates the capsule's x axis down towards the tibia joint
    tibia_rod = TIBIA_LENGTH - FOOT_RADIUS
    out = f"  <!-- leg {name} -->\n"
    # coxa link: the femur servo on its bracket, between coxa and femur axes
    out += f'  <link name="{name}_coxa_link">\n'
    out += inertial(spec.coxa_mass, (COXA_LENGTH / 2, 0, 0), box_inertia(spec.coxa_mass, COXA_LENGTH, 0.035, 0.035))
    out += (
        f'    <visual>\n      <origin xyz="{COXA_LENGTH / 2:.6g} 0 0" rpy="0 0 0"/>\n'
        f'      <geometry><box size="{COXA_LENGTH:.6g} 0.035 0.035"/></geometry>\n    </visual>\n'
    )
    out += "  </link>\n"
    # femur link: capsule from the femur axis to the tibia axis
    out += f'  <link name="{name}_femur_link">\n'
    out += inertial(spec.femur_mass, (fx / 2, 0, fz / 2), rod_inertia(spec.femur_mass, femur_len, FEMUR_RADIUS, "x"))
    out += (
        f'    <collision>\n      <origin xyz="{fx / 2:.6g} 0 {fz / 2:.6g}" '
        f'rpy="0 {math.pi / 2 + femur_pitch:.6g} 0"/>\n'
        f"      <geometry>{capsule(FEMUR_RADIUS, femur_len)}</geometry>\n    </collision>\n"
    )
    out += "  </link>\n"
    # tibia link: vertical capsule down from the tibia axis, sphere foot at the tip
    out += f'  <link name="{name}_tibia_link">\n'
    out += inertial(
        spec.tibia_mass, (0, 0, -TIBIA_LENGTH / 2), rod_inertia(spec.tibia_mass, TIBIA_LENGTH, TIBIA_RADIUS, "z")
    )
    out += (
        f'    <collision name="{name}_tibia">\n      <origin xyz="0 0 {-tibia_rod / 2:.6g}" rpy="0 0 0"/>\n'
        f"      <geometry>{capsule(TIBIA_RADIUS, tibia_rod)}</geometry>\n    </collision>\n"
        f'    <collision name="{name}_foot">\n      <origin xyz="0 0 {-tibia_rod:.6g}" rpy="0 0 0"/>\n'
        f'      <geometry><sphere radius="{FOOT_RADIUS}"/></geometry>\n    </collision>\n'
    )
    out += "  </link>\n"
    yaw_rad = math.radians(yaw)
    out += joint(
        f"{name}_coxa",
        "base_link",
        f"{name}_coxa_link",
        (x, y, z),
        (0, 0, yaw_rad),
        (0, 0, 1),
        spec.limits["coxa"],
        spec.joint_damping,
    )
    out += joint(
        f"{name}_femur",
        f"{name}_coxa_link",
        f"{name}_femur_link",
        (COXA_LENGTH, 0, 0),
        (0, 0, 0),
        (0, -1, 0),
        spec.limits["femur"],
        spec.joint_damping,
    )
    out += joint(
        f"{name}_tibia",
        f"{name}_femur_link",
        f"{name}_tibia_link",
        (fx, 0, fz),
        (0, 0, 0),
        (0, -1, 0),
        spec.limits["tibia"],
        spec.joint_damping,
    )
    return out


def capsule(radius: float, length: float) -> str:
    """A URDF capsule of ``radius`` [m] and cylinder ``length`` [m] between its caps' centres, readable by every
    common URDF consumer: ``length`` is what MuJoCo's compiler and urdfdom read, ``height`` what Newton reads."""
    return f'<capsule radius="{radius}" length="{length:.6g}" height="{length:.6g}"/>'


def make_urdf(spec: RobotSpec = DESIGN) -> str:
    sx, sy, sz = BODY_SIZE
    out = '<?xml version="1.0"?>\n<!-- Generated by robots/phantomx/make_urdf.py; do not edit by hand. -->\n'
    out += f"<!-- {spec.comment} -->\n"
    out += f'<robot name="{spec.robot_name}">\n'
    out += '  <link name="base_link">\n'
    out += inertial(spec.body_mass, (0, 0, 0), box_inertia(spec.body_mass, sx, sy, sz))
    out += (
        f'    <collision name="body">\n      <origin xyz="0 0 0" rpy="0 0 0"/>\n'
        f'      <geometry><box size="{sx} {sy} {sz}"/></geometry>\n    </collision>\n'
    )
    out += "  </link>\n"
    for name in COXA_MOUNTS:
        out += leg(name, spec)
    out += "</robot>\n"
    return out


if __name__ == "__main__":
    for robot in ROBOTS:
        path = Path(__file__).with_name(robot.file)
        path.write_text(make_urdf(robot))
        print(f"wrote {path}")
