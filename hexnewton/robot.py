"""The PhantomX MK-II as data: leg order, joint names, the neighbour ring, and the URDF it is built from.

Everything that depends on which leg is which (observation layout, policies, action mirroring, tests)
reads it from here, so the robot is defined once.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from hexnewton.errors import ConfigError

REPO_ROOT = Path(__file__).resolve().parent.parent
ROBOTS_DIR = "robots"
DEFAULT_URDF_NAME = f"{ROBOTS_DIR}/phantomx/phantomx.urdf"
"""The default robot as run configs store it: relative to the repository root, so a run stays valid in any clone."""
DEFAULT_URDF = REPO_ROOT / DEFAULT_URDF_NAME

LEG_NAMES: tuple[str, ...] = ("lf", "lm", "lr", "rf", "rm", "rr")
"""Leg order used throughout: left/right x front/middle/rear."""

SEGMENT_NAMES: tuple[str, ...] = ("coxa", "femur", "tibia")
"""Segments (and the revolute joint that moves each) from body to foot."""

JOINT_NAMES: tuple[str, ...] = tuple(f"{leg}_{seg}" for leg in LEG_NAMES for seg in SEGMENT_NAMES)
"""The 18 actuated joints in action order (leg-major)."""

LINK_NAMES: tuple[str, ...] = tuple(f"{leg}_{seg}_link" for leg in LEG_NAMES for seg in SEGMENT_NAMES)
"""Child link of each joint, in the same order."""

BASE_LINK = "base_link"

NEIGHBOUR_RING: dict[str, tuple[str, str]] = {
    "lf": ("lm", "rf"),
    "lm": ("lf", "lr"),
    "lr": ("lm", "rr"),
    "rf": ("rm", "lf"),
    "rm": ("rf", "rr"),
    "rr": ("rm", "lr"),
}
"""The paper's ring lf-lm-lr-rr-rm-rf-lf: front legs see each other across the body, rear legs too."""

MIRRORED_JOINTS: tuple[str, ...] = ("lf_coxa", "lm_coxa", "lr_coxa")
"""Joints whose command is sign-flipped, so that +1 swings every leg forward."""


def joint_command_signs() -> list[float]:
    """+1 or -1 per joint in action order (left coxa joints mirrored)."""
    return [-1.0 if name in MIRRORED_JOINTS else 1.0 for name in JOINT_NAMES]


_REPLACED_URDFS: set[str] = set()


def resolve_urdf(path: str | Path) -> Path:
    """The file a run config's ``env.urdf`` names, on this machine.

    An absolute path is taken as it is; a relative one from the working directory if it exists there, else from the
    repository root (``robots/phantomx/phantomx.urdf`` names the same robot in every clone). An absolute path that does
    not exist but lies in a ``robots/<robot>/`` folder (a run trained in another checkout, which stored its own
    absolute path) is taken as this checkout's robot of the same name, and that is said once per path.
    """
    path = Path(path)
    if not path.is_absolute():
        return path.resolve() if path.is_file() else REPO_ROOT / path
    if path.is_file():
        return path
    parts = path.parts
    if ROBOTS_DIR in parts[:-1]:
        inside = Path(*parts[len(parts) - 1 - parts[::-1].index(ROBOTS_DIR) :])
        here = REPO_ROOT / inside
        if here.is_file():
            if str(path) not in _REPLACED_URDFS:
                _REPLACED_URDFS.add(str(path))
                print(
                    f"note: URDF '{path}' does not exist on this machine (a run made in another checkout); "
                    f"using this checkout's '{inside.as_posix()}'",
                    flush=True,
                )
            return here
    return path


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    parent: str
    child: str
    lower: float
    upper: float
    effort: float
    velocity: float


def validate_urdf(path: str | Path) -> dict[str, UrdfJoint]:
    """Check that ``path`` is a URDF of the hexapod this package expects; return its revolute joints.

    Raises:
        ConfigError: the file is missing, is not XML, or lacks a joint or limit the environment needs.
    """
    path = resolve_urdf(path)
    if not path.is_file():
        raise ConfigError(f"URDF file '{path}' does not exist (the default robot is '{DEFAULT_URDF_NAME}')")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as err:
        raise ConfigError(f"URDF file '{path}' is not valid XML: {err}") from err
    if root.tag != "robot":
        raise ConfigError(f"URDF file '{path}' has root element <{root.tag}>, expected <robot>")
    links = {link.get("name") for link in root.findall("link")}
    if BASE_LINK not in links:
        raise ConfigError(f"URDF file '{path}' has no link '{BASE_LINK}' (links found: {sorted(links)})")
    joints: dict[str, UrdfJoint] = {}
    for el in root.findall("joint"):
        name = el.get("name")
        if name not in JOINT_NAMES:
            continue
        if el.get("type") != "revolute":
            raise ConfigError(f"URDF joint '{name}' in '{path}' must be revolute, not '{el.get('type')}'")
        limit = el.find("limit")
        if limit is None or any(limit.get(k) is None for k in ("lower", "upper", "effort", "velocity")):
            raise ConfigError(f"URDF joint '{name}' in '{path}' needs <limit lower upper effort velocity>")
        joints[name] = UrdfJoint(
            name=name,
            parent=el.find("parent").get("link"),
            child=el.find("child").get("link"),
            lower=float(limit.get("lower")),
            upper=float(limit.get("upper")),
            effort=float(limit.get("effort")),
            velocity=float(limit.get("velocity")),
        )
    missing = [name for name in JOINT_NAMES if name not in joints]
    if missing:
        raise ConfigError(
            f"URDF file '{path}' lacks the joints {missing}; a hexapod needs the 18 revolute joints "
            f"<leg>_<segment> for legs {list(LEG_NAMES)} and segments {list(SEGMENT_NAMES)}"
        )
    for name, link in zip(JOINT_NAMES, LINK_NAMES):
        if joints[name].child != link:
            raise ConfigError(f"URDF joint '{name}' in '{path}' must move link '{link}', not '{joints[name].child}'")
    return joints
