"""The PhantomX URDF: facts from REFERENCE.md, physical consistency, and the URDF validator."""

import math
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from hexnewton.errors import ConfigError
from hexnewton.robot import DEFAULT_URDF, JOINT_NAMES, LEG_NAMES, validate_urdf

# REFERENCE.md: coxa joint positions in the body frame [m]
REFERENCE_COXA = {
    "lf": (0.1248, 0.06164, 0.0011),
    "lm": (0.0, 0.1034, 0.0011),
    "lr": (-0.1248, 0.06164, 0.0011),
    "rf": (0.1248, -0.06164, 0.0011),
    "rm": (0.0, -0.1034, 0.0011),
    "rr": (-0.1248, -0.06164, 0.0011),
}


@pytest.fixture(scope="module")
def urdf():
    return ET.parse(DEFAULT_URDF).getroot()


def make_urdf_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_urdf", DEFAULT_URDF.parent / "make_urdf.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass looks its module up there
    spec.loader.exec_module(module)
    return module


def test_urdfs_are_what_the_generator_writes():
    module = make_urdf_module()
    assert DEFAULT_URDF.read_text() == module.make_urdf(), "run python robots/phantomx/make_urdf.py"
    for robot in module.ROBOTS:
        written = (DEFAULT_URDF.parent / robot.file).read_text()
        assert written == module.make_urdf(robot), "run python robots/phantomx/make_urdf.py"
    assert [robot.file for robot in module.ROBOTS] == ["phantomx.urdf", "phantomx_reference.urdf"]


def total_mass(root) -> float:
    return sum(float(link.find("inertial/mass").get("value")) for link in root.findall("link"))


def test_reference_robot_has_the_originals_masses_ranges_and_no_damping():
    from hexnewton.robot import DEFAULT_URDF as design

    reference = ET.parse(design.parent / "phantomx_reference.urdf").getroot()
    assert total_mass(reference) == pytest.approx(1.0 + 24 * 0.3244)  # 8.78 kg
    assert total_mass(ET.parse(design).getroot()) == pytest.approx(2.08, abs=0.01)
    widths = {}
    for joint in reference.findall("joint"):
        if joint.get("type") != "revolute":
            continue
        lo, hi = float(joint.find("limit").get("lower")), float(joint.find("limit").get("upper"))
        widths.setdefault(joint.get("name").split("_")[1], set()).add(round(hi - lo, 5))
        assert float(joint.find("dynamics").get("damping")) == 0.0
    assert widths == {"coxa": {1.0472}, "femur": {1.0}, "tibia": {0.5}}
    assert set(validate_urdf(design.parent / "phantomx_reference.urdf")) == set(JOINT_NAMES)


def _original_left_front_leg(thigh: float, tibia: float):
    """Tibia joint and tibia direction of the original's left front leg (REFERENCE.md's joint frames, coxa at 0),
    in that leg's plane: (outward, up) from the coxa joint [m]. The tibia points along its frame's z axis."""
    from scipy.spatial.transform import Rotation

    def frame(xyz, rpy, about_x=0.0):
        m = np.eye(4)
        m[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix() @ Rotation.from_euler("x", about_x).as_matrix()
        m[:3, 3] = xyz
        return m

    c1 = frame((0.1248, 0.06164, 0.001116), (0, 4.7123, 2.356194))
    c2 = c1 @ frame((0, -0.054, 0), (0, 1.5704, 3.14159))
    thigh_frame = c2 @ frame((0, 0, 0), (0, 3.14159, 3.14159), thigh)
    tibia_frame = thigh_frame @ frame((0, -0.0645, -0.0145), (-1.5707, 0, 3.14159), tibia)
    outward = np.array([math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0])
    joint = tibia_frame[:3, 3] - c1[:3, 3]
    direction = tibia_frame[:3, 2]
    return np.array([joint @ outward, joint[2]]), np.array([direction @ outward, direction[2]])


def _left_front_leg(femur: float, tibia: float):
    """The same for this model's joint conventions (femur axis -y, tibia axis -y, zero: femur horizontal, tibia
    vertical)."""
    joint = np.array([0.054, 0.0]) + np.array(
        [0.0645 * math.cos(femur) + 0.0145 * math.sin(femur), 0.0645 * math.sin(femur) - 0.0145 * math.cos(femur)]
    )
    return joint, np.array([math.sin(femur + tibia), -math.cos(femur + tibia)])


def test_reference_ranges_are_the_originals_mapped_by_forward_kinematics():
    """At every corner of the original's femur/tibia ranges the original's leg and this model's leg, at the mapped
    angles, put the tibia joint at the same place and point the tibia the same way."""
    module = make_urdf_module()
    original, mapped = module.ORIGINAL_LIMITS, module.reference_limits()
    for i in (0, 1):
        for j in (0, 1):
            theirs = _original_left_front_leg(original["femur"][i], original["tibia"][j])
            ours = _left_front_leg(mapped["femur"][1 - i], mapped["tibia"][j])
            np.testing.assert_allclose(theirs[0], ours[0], atol=2e-4)
            np.testing.assert_allclose(theirs[1], ours[1], atol=2e-3)
            assert ours[1][1] < 0, "the foot is below the tibia joint everywhere in the range"


def test_eighteen_revolute_joints_with_limits(urdf):
    joints = {j.get("name"): j for j in urdf.findall("joint")}
    assert sorted(joints) == sorted(JOINT_NAMES)
    for name, joint in joints.items():
        assert joint.get("type") == "revolute"
        limit = joint.find("limit")
        lower, upper = float(limit.get("lower")), float(limit.get("upper"))
        assert lower < 0 < upper, name
        assert float(limit.get("effort")) == pytest.approx(2.8)
        assert float(limit.get("velocity")) == pytest.approx(5.65)
        if name.endswith("coxa"):
            assert (lower, upper) == pytest.approx((-0.5236, 0.5236))


def test_coxa_positions_match_reference(urdf):
    joints = {j.get("name"): j for j in urdf.findall("joint")}
    for leg, expected in REFERENCE_COXA.items():
        xyz = [float(v) for v in joints[f"{leg}_coxa"].find("origin").get("xyz").split()]
        assert np.allclose(xyz, expected, atol=1e-3), leg


def test_total_mass_in_range_and_inertias_physical(urdf):
    total = 0.0
    for link in urdf.findall("link"):
        inertial = link.find("inertial")
        m = float(inertial.find("mass").get("value"))
        i = inertial.find("inertia")
        ixx, iyy, izz = (float(i.get(k)) for k in ("ixx", "iyy", "izz"))
        assert m > 0 and min(ixx, iyy, izz) > 0
        # triangle inequality of principal moments: a real rigid body satisfies it
        assert ixx + iyy >= izz and iyy + izz >= ixx and ixx + izz >= iyy, link.get("name")
        total += m
    assert 1.5 <= total <= 2.5


def test_six_sphere_feet(urdf):
    feet = [
        link.get("name")
        for link in urdf.findall("link")
        for col in link.findall("collision")
        if col.find("geometry").find("sphere") is not None
    ]
    assert sorted(feet) == sorted(f"{leg}_tibia_link" for leg in LEG_NAMES)


def test_validate_urdf_accepts_the_robot():
    joints = validate_urdf(DEFAULT_URDF)
    assert len(joints) == 18 and math.isclose(joints["lf_coxa"].upper, 0.5236)


def test_validate_urdf_names_a_missing_joint(tmp_path):
    root = ET.parse(DEFAULT_URDF).getroot()
    root.remove(next(j for j in root.findall("joint") if j.get("name") == "rm_femur"))
    path = tmp_path / "broken.urdf"
    ET.ElementTree(root).write(path)
    with pytest.raises(ConfigError, match="rm_femur"):
        validate_urdf(path)


def test_validate_urdf_missing_file_and_bad_xml(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        validate_urdf(tmp_path / "nope.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot><link name='base_link'>")
    with pytest.raises(ConfigError, match="not valid XML"):
        validate_urdf(bad)


def test_run_configs_name_the_robot_by_a_path_that_holds_in_any_clone(tmp_path, monkeypatch, capsys):
    """The default is stored relative to the repository; an absolute path of another checkout (as runs trained before
    stored it) is taken as this checkout's robot of that name, said once; any other missing path stays missing."""
    from hexnewton.config import EnvCfg
    from hexnewton.robot import DEFAULT_URDF_NAME, resolve_urdf

    assert EnvCfg().urdf == DEFAULT_URDF_NAME and not DEFAULT_URDF_NAME.startswith("/")
    monkeypatch.chdir(tmp_path)  # a working directory outside the checkout
    assert resolve_urdf(DEFAULT_URDF_NAME) == DEFAULT_URDF
    elsewhere = tmp_path / "someone" / "old-clone" / DEFAULT_URDF_NAME
    assert resolve_urdf(elsewhere) == DEFAULT_URDF and resolve_urdf(str(elsewhere)) == DEFAULT_URDF
    said = capsys.readouterr().out
    assert said.count("note: URDF") == 1 and str(elsewhere) in said and f"'{DEFAULT_URDF_NAME}'" in said
    assert validate_urdf(elsewhere).keys() == validate_urdf(DEFAULT_URDF).keys()
    own = tmp_path / "mine.urdf"
    own.write_text(DEFAULT_URDF.read_text())
    assert resolve_urdf("mine.urdf") == own  # relative to the working directory first
    with pytest.raises(ConfigError, match="does not exist"):
        validate_urdf(tmp_path / "robots" / "phantomx" / "no_such_robot.urdf")
    with pytest.raises(ConfigError, match="does not exist"):
        validate_urdf("/nowhere/at/all.urdf")


@pytest.mark.parametrize("name", ["phantomx.urdf", "phantomx_reference.urdf"])
def test_the_urdf_loads_in_mujocos_compiler_with_the_same_shapes_masses_and_inertias(name):
    """The URDFs are portable: MuJoCo's compiler (which reads a capsule's ``length``, where Newton reads ``height``)
    builds every collision shape at the size Newton does, and every link it keeps as a body (the root is fused into
    MuJoCo's world) with the URDF's mass and principal moments of inertia."""
    import mujoco

    path = DEFAULT_URDF.parent / name
    model = mujoco.MjModel.from_xml_path(str(path))
    root = ET.parse(path).getroot()
    capsules = root.findall(".//collision/geometry/capsule")
    assert capsules and all(c.get("length") == c.get("height") for c in capsules)
    assert model.ngeom == len(root.findall(".//collision"))
    mj_capsules = sorted(
        (round(float(model.geom_size[g][0]), 6), round(float(model.geom_size[g][1]), 6))
        for g in range(model.ngeom)
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
    )
    assert mj_capsules == sorted(
        (round(float(c.get("radius")), 6), round(float(c.get("height")) / 2, 6)) for c in capsules
    )
    for link in root.findall("link"):
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, link.get("name"))
        if body < 0:  # the root link, fused into the world
            continue
        assert float(model.body_mass[body]) == pytest.approx(float(link.find("inertial/mass").get("value")), rel=1e-6)
        i = link.find("inertial/inertia").attrib
        tensor = np.array(
            [
                [float(i["ixx"]), float(i["ixy"]), float(i["ixz"])],
                [float(i["ixy"]), float(i["iyy"]), float(i["iyz"])],
                [float(i["ixz"]), float(i["iyz"]), float(i["izz"])],
            ]
        )
        assert np.sort(model.body_inertia[body]) == pytest.approx(np.sort(np.linalg.eigvalsh(tensor)), rel=1e-5)
    kept = sum(
        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, link.get("name")) >= 0 for link in root.findall("link")
    )
    assert kept == len(root.findall("link")) - 1
