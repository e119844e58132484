"""The PhantomX URDF: facts from REFERENCE.md, physical consistency, and the URDF validator."""

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from hexnewton.errors import ConfigError
from hexnewton.robot import DEFAULT_URDF, JOINT_NAMES, LEG_NAMES, validate_urdf

# REFERENCE.md: coxa joint positions in the body frame [m]
REFERENCE_COXA = {
    "lf": (0.1248, 0.06164, 0.0011), "lm": (0.0, 0.1034, 0.0011), "lr": (-0.1248, 0.06164, 0.0011),
    "rf": (0.1248, -0.06164, 0.0011), "rm": (0.0, -0.1034, 0.0011), "rr": (-0.1248, -0.06164, 0.0011),
}


@pytest.fixture(scope="module")
def urdf():
    return ET.parse(DEFAULT_URDF).getroot()


def test_urdf_is_what_the_generator_writes():
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_urdf", DEFAULT_URDF.parent / "make_urdf.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert DEFAULT_URDF.read_text() == module.make_urdf(), "run python robots/phantomx/make_urdf.py"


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
    feet = [link.get("name") for link in urdf.findall("link")
            for col in link.findall("collision") if col.find("geometry").find("sphere") is not None]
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
