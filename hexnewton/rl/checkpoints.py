"""Checkpoint files: written atomically, read with a clear error when a file is not a hexnewton checkpoint,
found newest-first in a run directory. Needs only torch, so scripts that handle checkpoints without training
(exporting a study, resuming's file lookup) start without importing the simulator."""

from __future__ import annotations

import os
import pickle
import sys
from pathlib import Path

import torch

from hexnewton.errors import ConfigError

CHECKPOINT_FORMAT = "hexnewton-checkpoint-1"


def atomic_torch_save(obj, path: Path) -> None:
    """Write to a temporary file in the same folder, flush it to disk, then rename over ``path``."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_checkpoint(path: str | Path) -> dict:
    """Load a hexnewton checkpoint, or raise ConfigError saying why it is not one."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"checkpoint '{path}' does not exist")
    try:
        # tensors and plain data only: a file that needs more (any other object, code to run) is refused unread
        data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        lines = [line.strip() for line in str(err).splitlines() if line.strip()]
        unsafe = [line.split(" was not an allowed global")[0] for line in lines if "GLOBAL" in line]
        if not unsafe:  # not a pickle at all
            detail = next((line for line in lines if line.startswith("Unsupported")), lines[0] if lines else "")
            raise ConfigError(
                f"checkpoint '{path}' cannot be read ({detail[:160]}); it is corrupt or not a torch file"
            ) from None
        raise ConfigError(
            f"checkpoint '{path}' holds objects other than tensors and plain data, which hexnewton "
            f"checkpoints never do; refused without running them ({unsafe[0][:160]})"
        ) from None
    except Exception as err:  # noqa: BLE001 - any other failure to read means "not a checkpoint"
        raise ConfigError(
            f"checkpoint '{path}' cannot be read ({type(err).__name__}: {err}); it is corrupt or not a torch file"
        ) from None
    infos = data.get("infos") if isinstance(data, dict) else None
    if not isinstance(infos, dict) or infos.get("format") != CHECKPOINT_FORMAT:
        raise ConfigError(
            f"'{path}' is not a hexnewton checkpoint (no '{CHECKPOINT_FORMAT}' record); train one with scripts/train.py"
        )
    bad = non_finite_parameters(data)
    if bad:
        raise ConfigError(
            f"checkpoint '{path}' holds non-finite parameters ({', '.join(bad[:3])}"
            f"{', ...' if len(bad) > 3 else ''}): its training diverged; use an earlier checkpoint"
        )
    return data


def non_finite_parameters(data: dict) -> list[str]:
    """The names of the network tensors in a checkpoint's state dicts that hold NaN or infinity."""
    bad = []
    for part in ("actor_state_dict", "critic_state_dict"):
        for name, tensor in (data.get(part) or {}).items():
            if isinstance(tensor, torch.Tensor) and tensor.is_floating_point() and not torch.isfinite(tensor).all():
                bad.append(f"{part.split('_')[0]}.{name}")
    return bad


def save_actor_only(checkpoint: str | Path, out: str | Path) -> None:
    """A copy of ``checkpoint`` with the actor alone (no critic, no optimizer state): enough to play, evaluate and
    export the controller, a fifth of the size; training cannot resume from it."""
    data = read_checkpoint(checkpoint)
    slim = {
        "actor_state_dict": data["actor_state_dict"],
        "iter": data["iter"],
        "infos": {**data["infos"], "actor_only": True},
    }
    atomic_torch_save(slim, Path(out))


def checkpoints_in(run_dir: Path) -> list[Path]:
    """model_<iterations>.pt files of a run, newest first."""
    found = [p for p in run_dir.glob("model_*.pt") if p.stem.split("_")[-1].isdigit()]
    return sorted(found, key=lambda p: int(p.stem.split("_")[-1]), reverse=True)


def newest_valid_checkpoint(target: str | Path) -> Path:
    """``target`` itself if it is a file, else the newest checkpoint in the run directory that loads."""
    target = Path(target)
    if target.is_file():
        read_checkpoint(target)
        return target
    if not target.is_dir():
        raise ConfigError(f"resume target '{target}' is neither a checkpoint file nor a run directory")
    problems = []
    for path in checkpoints_in(target):
        try:
            read_checkpoint(path)
            for problem in problems:  # newer checkpoints that do not load are named, not skipped in silence
                print(f"note: skipped {problem}", file=sys.stderr)
            return path
        except ConfigError as err:
            problems.append(str(err))
    raise ConfigError(
        f"run directory '{target}' holds no valid checkpoint" + (f" ({'; '.join(problems)})" if problems else "")
    )
