"""Study profiles: the original's set-up (``paper``) and this project's scaled one (``scaled``), factor by factor.

A profile names the training task of each kind of ground and how controllers are evaluated. Where the two profiles'
tasks differ, every differing setting belongs to one *factor* (``FACTORS``). A study *variant* is a profile with some
factors taken from the other one: the paper profile with the PPO regime of the scaled one, say. That is the factor
ablation: which of the differences moves the decentralized-minus-centralized result.

    config_for("paper", "flat", swapped=["ppo"])       # hexapod_flat_paper with the scaled PPO settings
    evaluation_terrain("paper", "rough_010", [])       # the untiled 0.10 m map of friction 1, no ground beyond it
"""

from __future__ import annotations

from dataclasses import dataclass

from omegaconf import DictConfig, OmegaConf

from hexnewton.config import EXECUTION_ONLY_OVERRIDES, changed_keys, config_from_dict, eval_terrain, load_config
from hexnewton.errors import ConfigError


@dataclass(frozen=True)
class Profile:
    tasks: dict[str, str]  # kind of ground ("flat", "rough") -> training task
    stochastic_evaluation: bool  # evaluation episodes sample the policy's actions (the original) or take their mean
    evaluation_joint_noise: float  # [rad] each joint of an evaluation episode's start moved by up to this much
    evaluation_terrains: tuple[str, ...]  # the study's evaluation conditions (TERRAIN_KINDS) unless it names others


PAPERS_TERRAINS = ("flat", "rough_005", "rough_010", "rough_015")
PROFILES: dict[str, Profile] = {
    "paper": Profile(
        tasks={"flat": "hexapod_flat_paper", "rough": "hexapod_rough_paper"},
        stochastic_evaluation=True,
        evaluation_joint_noise=0.0,
        evaluation_terrains=(*PAPERS_TERRAINS, "bumpy_2cm", "bumpy_4cm"),
    ),
    "scaled": Profile(
        tasks={"flat": "hexapod_flat", "rough": "hexapod_rough"},
        stochastic_evaluation=False,
        evaluation_joint_noise=0.05,
        evaluation_terrains=PAPERS_TERRAINS,
    ),
}

FACTORS: dict[str, tuple[str, ...]] = {
    "ppo": ("num_envs", "max_iterations", "total_env_steps", "save_interval", "policy.init_std", "ppo"),
    "episode": (
        "env.terminate_on_self_collision",
        "env.terminate_on_body_contact",
        "env.terminate_on_flip",
        "env.zero_reward_on_collision",
        "env.reset_mode",
        "env.drop_height",
        "env.settle_time",
    ),
    "robot": ("env.urdf", "env.armature"),
    "friction": ("env.terrain.friction", "env.solver.cone"),
    "map": ("env.terrain.params", "env.spawn_point", "env.off_terrain"),
    "evaluation": (),
}
"""The settings of each factor (a key names a setting or a whole section). ``evaluation`` is how the controllers are
evaluated (``Profile.stochastic_evaluation`` and ``evaluation_joint_noise``), not a training setting. ``friction``
carries the friction cone with the friction: MuJoCo's pyramidal cones let a robot sink into ground of friction 10."""

TERRAIN_KINDS = {
    "flat": "flat",
    "rough_005": "rough",
    "rough_010": "rough",
    "rough_015": "rough",
    "bumpy_2cm": "rough",
    "bumpy_4cm": "rough",
    "steps_4cm": "rough",
    "slope_10deg": "rough",
}
"""The study's evaluation conditions and the kind of ground of each."""

TRAIN_TERRAINS = {"flat": "flat", "rough_010": "rough"}
"""The study's training conditions and the kind of ground of each."""


def check_swapped(swapped: list[str]) -> None:
    unknown = [f for f in swapped if f not in FACTORS]
    if unknown:
        raise ConfigError(f"unknown factors {unknown}; accepted: {list(FACTORS)}")


def check_train_terrain(train_terrain: str) -> None:
    if train_terrain not in TRAIN_TERRAINS:
        raise ConfigError(f"unknown training terrain '{train_terrain}'; accepted: {sorted(TRAIN_TERRAINS)}")


def other(profile: str) -> str:
    if profile not in PROFILES:
        raise ConfigError(f"unknown profile '{profile}'; accepted: {list(PROFILES)}")
    return "scaled" if profile == "paper" else "paper"


def config_for(
    profile: str, train_terrain: str, swapped: list[str] | tuple[str, ...] = (), overrides: list[str] | None = None
) -> DictConfig:
    """The training config of ``profile`` on ``train_terrain`` (a key of TRAIN_TERRAINS) with the settings of the
    ``swapped`` factors taken from the other profile's task of the same ground, then ``overrides``."""
    check_swapped(list(swapped))
    check_train_terrain(train_terrain)
    kind = TRAIN_TERRAINS[train_terrain]
    own = OmegaConf.to_container(load_config([f"task={PROFILES[profile].tasks[kind]}"]))
    donor = OmegaConf.to_container(load_config([f"task={PROFILES[other(profile)].tasks[kind]}"]))
    for factor in swapped:
        for key in FACTORS[factor]:
            _set(own, key, _get(donor, key))
    name = "+".join([profile, *swapped]) if swapped else profile
    return config_from_dict(own, overrides, source=f"the {name} profile on {train_terrain}")


def evaluation_settings(profile: str, swapped: list[str] | tuple[str, ...] = ()) -> Profile:
    """How the controllers of a variant are evaluated: its profile's way, or the other's with ``evaluation`` swapped."""
    check_swapped(list(swapped))
    return PROFILES[other(profile) if "evaluation" in swapped else profile]


FALL_MEASURES = {
    "falls": "the body touched the ground after it was clear of it, or flipped",
    "flips": "the body flipped",
}
"""The two counts of fallen episodes (summary columns of hexnewton.evaluation.episodes.summarize), and what each
counts; which of them a variant's falls are: :func:`body_contact_is_a_fall`."""


def body_contact_is_a_fall(profile: str, swapped: list[str] | tuple[str, ...] = ()) -> bool:
    """Whether a variant's falls count the body touching the ground: where its training ends episodes on body
    contact (the scaled profile). The paper's episodes go on with the body on the ground, and its controllers' gaits
    let the body touch it unperturbed, so there a fall is a flip."""
    return bool(config_for(profile, "flat", swapped).env.terminate_on_body_contact)


def evaluation_terrain(profile: str, condition: str, swapped: list[str] | tuple[str, ...] = ()) -> dict:
    """The ground of evaluation ``condition`` (a key of TERRAIN_KINDS) for a variant: the evaluation
    map of tasks/eval_terrains.yaml (its height and seed: ground no controller trained on) laid out as the variant's
    training ground of that kind lies (tiling, friction), and what leaving it does (``env.off_terrain``). Returns the
    overrides for an evaluation config: ``env.terrain`` as a dict, and ``env.off_terrain``, ``env.spawn_point``."""
    if condition not in TERRAIN_KINDS:
        raise ConfigError(f"unknown evaluation condition '{condition}'; accepted: {sorted(TERRAIN_KINDS)}")
    kind = TERRAIN_KINDS[condition]
    train = config_for(profile, next(t for t, k in TRAIN_TERRAINS.items() if k == kind), swapped)
    terrain = OmegaConf.to_container(eval_terrain(condition))
    terrain["friction"] = float(train.env.terrain.friction)
    for key in ("tiles_x", "tiles_y"):
        if key in train.env.terrain.params:
            terrain["params"][key] = int(train.env.terrain.params[key])
    spawn = train.env.spawn_point
    return {
        "env.terrain": terrain,
        "env.off_terrain": str(train.env.off_terrain),
        "env.spawn_point": list(spawn) if spawn is not None else None,
    }


def differing_keys(profile_a: str = "paper", profile_b: str = "scaled") -> dict[str, set[str]]:
    """Per kind of ground, the settings (dotted keys) in which the two profiles' tasks differ, ``task`` and the
    settings that only change how a run executes (config.EXECUTION_ONLY_OVERRIDES: the constraint Jacobian's storage)
    aside."""
    out = {}
    for kind in ("flat", "rough"):
        a = OmegaConf.to_container(load_config([f"task={PROFILES[profile_a].tasks[kind]}"]))
        b = OmegaConf.to_container(load_config([f"task={PROFILES[profile_b].tasks[kind]}"]))
        out[kind] = set(changed_keys(a, b)) - {"task", *EXECUTION_ONLY_OVERRIDES}
    return out


def factor_of(key: str) -> str | None:
    """The factor a dotted setting belongs to, or None."""
    for factor, keys in FACTORS.items():
        if any(key == k or key.startswith(k + ".") for k in keys):
            return factor
    return None


def _get(tree: dict, dotted: str):
    for key in dotted.split("."):
        tree = tree[key]
    return tree


def _set(tree: dict, dotted: str, value) -> None:
    *path, last = dotted.split(".")
    for key in path:
        tree = tree[key]
    tree[last] = value
