"""A trained actor as files a robot or another program can run: TorchScript, and ONNX in one file with a batch axis
of any size, each checked against the other on a batch before it is kept (``scripts/play.py`` writes both)."""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

from hexnewton.errors import ConfigError

CHECK_BATCH = 5
"""Observations the two exports are compared on (a batch, so that the ONNX batch axis is exercised)."""
CHECK_TOLERANCE = 1e-5
"""[actions] Largest difference between the ONNX and TorchScript actions accepted (float32 rounding)."""


def export_policy(policy, folder: Path, stem: str) -> tuple[Path, Path, float]:
    """Write ``<stem>.pt`` (TorchScript) and ``<stem>.onnx`` (self-contained, batch axis ``batch``) of rsl-rl model
    ``policy`` (its deterministic actions) into ``folder``, each replacing an earlier file only once it is written
    and checked: the ONNX actions on CHECK_BATCH random observations must match TorchScript's within
    CHECK_TOLERANCE. Returns both paths and the largest difference seen."""
    folder.mkdir(parents=True, exist_ok=True)
    jit_path, onnx_path = folder / f"{stem}.pt", folder / f"{stem}.onnx"
    jit_model = policy.as_jit().to("cpu").eval()
    scripted = torch.jit.script(jit_model)
    onnx_model = policy.as_onnx(verbose=False).to("cpu").eval()
    obs = torch.randn(CHECK_BATCH, onnx_model.input_size, generator=torch.Generator().manual_seed(0))
    with tempfile.TemporaryDirectory(dir=folder, prefix=".export-") as tmp:
        tmp_jit, tmp_onnx = Path(tmp) / jit_path.name, Path(tmp) / onnx_path.name
        scripted.save(str(tmp_jit))
        write_onnx(onnx_model, tmp_onnx)
        with torch.no_grad():
            expected = torch.jit.load(str(tmp_jit))(obs).numpy()
        got = run_onnx(tmp_onnx, obs.numpy())
        difference = float(np.max(np.abs(got - expected)))
        if got.shape != expected.shape or not difference <= CHECK_TOLERANCE:
            raise ConfigError(
                f"the ONNX export of {stem} differs from its TorchScript export by {difference:.3g} on a "
                f"batch of {CHECK_BATCH} (shapes {got.shape} / {expected.shape}); nothing was written"
            )
        os.replace(tmp_jit, jit_path)
        os.replace(tmp_onnx, onnx_path)
    return jit_path, onnx_path, difference


def write_onnx(onnx_model: torch.nn.Module, path: Path) -> None:
    """``onnx_model`` (rsl-rl's ``as_onnx()``) as one ONNX file whose input ``obs`` and output ``actions`` have a batch
    axis of any size; the weights inside the file (torch's exporter may put them in ``<name>.data`` beside it)."""
    import onnx

    names_in, names_out = onnx_model.input_names, onnx_model.output_names
    with warnings.catch_warnings():
        # the leg layers pick one of two equal computations by batch size; the trace keeps one, right for any batch
        # (export_policy checks it on a batch)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        torch.onnx.export(
            onnx_model,
            onnx_model.get_dummy_inputs(),
            str(path),
            export_params=True,
            opset_version=18,
            input_names=names_in,
            output_names=names_out,
            dynamic_axes={name: {0: "batch"} for name in [*names_in, *names_out]},
            dynamo=False,
        )
    model = onnx.load(str(path))  # reads external data beside it, if any
    onnx.save_model(model, str(path), save_as_external_data=False)
    Path(f"{path}.data").unlink(missing_ok=True)


def run_onnx(path: Path, obs: np.ndarray) -> np.ndarray:
    """The actions an ONNX policy file gives for ``obs`` (batch x observation dim), with onnx's reference runtime."""
    import onnx
    from onnx.reference import ReferenceEvaluator

    return ReferenceEvaluator(onnx.load(str(path))).run(None, {"obs": obs.astype(np.float32)})[0]
