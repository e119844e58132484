"""Each group of envs' perturbations (``env.perturb``): the env's own setting, or one setting per group, so that the
controllers and perturbation levels sharing one simulator each meet their own (a robustness grid evaluates several
levels side by side), built into the arrays the kernels read (:class:`hexnewton.sim.kernels.Perturbations`)."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import warp as wp
from omegaconf import OmegaConf

from hexnewton.config import PerturbCfg, check_perturbations
from hexnewton.errors import ConfigError
from hexnewton.sim import kernels

PERTURB_FIELDS = tuple(f.name for f in fields(PerturbCfg))


def group_settings(base: PerturbCfg, per_group: list[dict] | None, num_groups: int, action_mode: str) -> list:
    """The perturbation setting of each of ``num_groups`` groups: ``base`` changed by that group's entry of
    ``per_group`` (``PerturbCfg`` field -> value; None: ``base`` for every group), each checked as
    ``env.perturb`` is."""
    if per_group is None:
        return [base] * num_groups
    if len(per_group) != num_groups:
        raise ConfigError(f"{len(per_group)} perturbation settings given for {num_groups} groups of envs")
    settings = []
    for overrides in per_group:
        unknown = sorted(set(overrides) - set(PERTURB_FIELDS))
        if unknown:
            raise ConfigError(f"unknown env.perturb keys {unknown}; accepted: {', '.join(PERTURB_FIELDS)}")
        merged = OmegaConf.merge(OmegaConf.structured(base), dict(overrides))
        setting = OmegaConf.to_object(merged)
        check_perturbations(setting, action_mode)
        settings.append(setting)
    return settings


def build(settings: list[PerturbCfg], group_size: int, obs_slices: dict, obs_dim: int, control_dt: float):
    """The kernels' :class:`~hexnewton.sim.kernels.Perturbations` of the groups' ``settings`` (on the current Warp
    device); ``obs_slices``: the actor observation's terms (hexnewton.layout.ObservationLayout.slices)."""
    g = len(settings)
    noise = np.zeros((g, obs_dim), dtype=np.float32)
    for k, p in enumerate(settings):
        for term, std in dict(p.obs_noise).items():
            noise[k, obs_slices[term]] = float(std)
    out = kernels.Perturbations()
    out.group_size = int(group_size)
    out.leg_torque_scale = wp.array(
        np.array([[float(v) for v in p.leg_torque_scale] for p in settings], dtype=np.float32), dtype=float
    )
    out.failed_leg = wp.array([int(p.failed_leg) for p in settings], dtype=int)
    out.fail_step = wp.array([math.ceil(p.failed_leg_after / control_dt - 1e-9) for p in settings], dtype=int)
    out.locked = wp.array([int(is_locked(p)) for p in settings], dtype=int)
    out.action_delay = wp.array([int(p.action_delay) for p in settings], dtype=int)
    out.push_force = wp.array([float(p.push_impulse) / control_dt for p in settings], dtype=float)
    out.push_interval = wp.array([max(1, round(p.push_interval / control_dt)) for p in settings], dtype=int)
    out.obs_noise_std = wp.array(noise, dtype=float)
    ranges = [[float(v) for v in p.friction] if list(p.friction) else [-1.0, -1.0] for p in settings]
    out.friction_range = wp.array(np.array(ranges, dtype=np.float32), dtype=float)
    out.friction_each_episode = wp.array([int(p.friction_redraw == "episode") for p in settings], dtype=int)
    return out


def any_friction_redraw(settings: list[PerturbCfg]) -> bool:
    return any(p.friction_redraw == "episode" for p in settings)


def any_noise(settings: list[PerturbCfg]) -> bool:
    return any(float(std) > 0 for p in settings for std in dict(p.obs_noise).values())


def any_push(settings: list[PerturbCfg]) -> bool:
    return any(p.push_impulse > 0 for p in settings)


def is_locked(p: PerturbCfg) -> bool:
    """Whether the setting locks a leg's joints (rather than letting it go limp, or failing none)."""
    return p.failed_leg >= 0 and p.failed_leg_mode == "locked"


def any_locked(settings: list[PerturbCfg]) -> bool:
    return any(is_locked(p) for p in settings)
