"""Write ``phantomx.urdf`` from the PhantomX MK-II facts (see README.md beside this file).

The URDF is committed; this script is how it was made, and ``tests/test_robot.py`` checks that the two
agree, so a change to a number here must be followed by ``python robots/phantomx/make_urdf.py``.

Frames: body x forward, y left, z up. Each leg hangs off a mount frame at its coxa position, yawed to the
leg's outward direction, so that in every leg frame x points away from the body. All joint angles are
zero in the standing pose: coxa straight out, femur horizontal, tibia vertical (foot straight down).
"""

from __future__ import annotations

import math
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

# --- masses [kg] -------------------------------------------------------------------------------------
SERVO_MASS = 0.0546  # Dynamixel AX-12A
BODY_MASS = 0.68 + 6 * SERVO_MASS  # plates, controller board, battery + the six coxa servos
COXA_MASS = SERVO_MASS + 0.020  # femur servo + bracket
FEMUR_MASS = SERVO_MASS + 0.020  # tibia servo + bracket
TIBIA_MASS = 0.030  # plastic tibia and foot

# --- joints ------------------------------------------------------------------------------------------
EFFORT_LIMIT = 2.8  # [N·m], as the reference simulation allowed
VELOCITY_LIMIT = 5.65  # [rad/s]
# Back-EMF of the geared servo: stall torque / no-load speed of an AX-12A ≈ 1.5 / 6.2 ≈ 0.24 N·m·s/rad;
# the reference's 2.8 N·m / 5.65 rad/s gives 0.5. We take 0.5 so that a saturated torque command settles
# near the reference's velocity limit.
JOINT_DAMPING = 0.5  # [N·m·s/rad]
# Limits [rad]. Coxa ±30° as in the reference. Femur: positive lifts the leg; -0.6 rad keeps the tibia
# joint above the body plane's underside when the leg pushes down, 1.2 rad is a high swing. Tibia:
# positive swings the foot outward; -0.9 rad stops the foot short of the body's side plates.
LIMITS = {"coxa": (-0.5236, 0.5236), "femur": (-0.6, 1.2), "tibia": (-0.9, 0.9)}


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


def joint(name: str, parent: str, child: str, xyz, rpy, axis, limits) -> str:
    lo, hi = limits
    return (
        f'  <joint name="{name}" type="revolute">\n'
        f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        f'    <origin xyz="{xyz[0]:.6g} {xyz[1]:.6g} {xyz[2]:.6g}" rpy="{rpy[0]:.6g} {rpy[1]:.6g} {rpy[2]:.6g}"/>\n'
        f'    <axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>\n'
        f'    <limit lower="{lo}" upper="{hi}" effort="{EFFORT_LIMIT}" velocity="{VELOCITY_LIMIT}"/>\n'
        f'    <dynamics damping="{JOINT_DAMPING}" friction="0.0"/>\n'
        "  </joint>\n"
    )


def leg(name: str) -> str:
    x, y, z, yaw = COXA_MOUNTS[name]
    fx, fz = FEMUR_OFFSET
    femur_len = math.hypot(fx, fz)
    femur_pitch = math.atan2(-fz, fx)  # rotates the capsule's x axis down towards the tibia joint
    tibia_rod = TIBIA_LENGTH - FOOT_RADIUS
    out = f"  <!-- leg {name} -->\n"
    # coxa link: the femur servo on its bracket, between coxa and femur axes
    out += f'  <link name="{name}_coxa_link">\n'
    out += inertial(COXA_MASS, (COXA_LENGTH / 2, 0, 0), box_inertia(COXA_MASS, COXA_LENGTH, 0.035, 0.035))
    out += (
        f'    <visual>\n      <origin xyz="{COXA_LENGTH / 2:.6g} 0 0" rpy="0 0 0"/>\n'
        f'      <geometry><box size="{COXA_LENGTH:.6g} 0.035 0.035"/></geometry>\n    </visual>\n'
    )
    out += "  </link>\n"
    # femur link: capsule from the femur axis to the tibia axis
    out += f'  <link name="{name}_femur_link">\n'
    out += inertial(FEMUR_MASS, (fx / 2, 0, fz / 2), rod_inertia(FEMUR_MASS, femur_len, FEMUR_RADIUS, "x"))
    out += (
        f'    <collision>\n      <origin xyz="{fx / 2:.6g} 0 {fz / 2:.6g}" '
        f'rpy="0 {math.pi / 2 + femur_pitch:.6g} 0"/>\n'
        f'      <geometry><capsule radius="{FEMUR_RADIUS}" height="{femur_len:.6g}"/></geometry>\n    </collision>\n'
    )
    out += "  </link>\n"
    # tibia link: vertical capsule down from the tibia axis, sphere foot at the tip
    out += f'  <link name="{name}_tibia_link">\n'
    out += inertial(TIBIA_MASS, (0, 0, -TIBIA_LENGTH / 2), rod_inertia(TIBIA_MASS, TIBIA_LENGTH, TIBIA_RADIUS, "z"))
    out += (
        f'    <collision name="{name}_tibia">\n      <origin xyz="0 0 {-tibia_rod / 2:.6g}" rpy="0 0 0"/>\n'
        f'      <geometry><capsule radius="{TIBIA_RADIUS}" height="{tibia_rod:.6g}"/></geometry>\n    </collision>\n'
        f'    <collision name="{name}_foot">\n      <origin xyz="0 0 {-tibia_rod:.6g}" rpy="0 0 0"/>\n'
        f'      <geometry><sphere radius="{FOOT_RADIUS}"/></geometry>\n    </collision>\n'
    )
    out += "  </link>\n"
    yaw_rad = math.radians(yaw)
    out += joint(f"{name}_coxa", "base_link", f"{name}_coxa_link", (x, y, z), (0, 0, yaw_rad), (0, 0, 1), LIMITS["coxa"])
    out += joint(
        f"{name}_femur", f"{name}_coxa_link", f"{name}_femur_link", (COXA_LENGTH, 0, 0), (0, 0, 0), (0, -1, 0),
        LIMITS["femur"],
    )
    out += joint(
        f"{name}_tibia", f"{name}_femur_link", f"{name}_tibia_link", (fx, 0, fz), (0, 0, 0), (0, -1, 0),
        LIMITS["tibia"],
    )
    return out


def make_urdf() -> str:
    sx, sy, sz = BODY_SIZE
    out = '<?xml version="1.0"?>\n<!-- Generated by robots/phantomx/make_urdf.py; do not edit by hand. -->\n'
    out += '<robot name="phantomx_mk2">\n'
    out += '  <link name="base_link">\n'
    out += inertial(BODY_MASS, (0, 0, 0), box_inertia(BODY_MASS, sx, sy, sz))
    out += (
        f'    <collision name="body">\n      <origin xyz="0 0 0" rpy="0 0 0"/>\n'
        f'      <geometry><box size="{sx} {sy} {sz}"/></geometry>\n    </collision>\n'
    )
    out += "  </link>\n"
    for name in COXA_MOUNTS:
        out += leg(name)
    out += "</robot>\n"
    return out


if __name__ == "__main__":
    path = Path(__file__).with_name("phantomx.urdf")
    path.write_text(make_urdf())
    print(f"wrote {path}")
