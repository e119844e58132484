"""requirements.lock: every dependency pinned, within pyproject.toml's ranges, in the form pip takes."""

from __future__ import annotations

import importlib
import tomllib

from conftest import REPO
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name


def test_the_lock_pins_every_declared_dependency_within_its_range():
    lock = importlib.import_module("hexnewton.lock")
    pins = {canonicalize_name(name): version for name, version in lock.read_lock().items()}
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    declared = [Requirement(r) for r in project["dependencies"] + project["optional-dependencies"]["dev"]]
    for requirement in declared:
        name = canonicalize_name(requirement.name)
        assert name in pins, f"{requirement.name} is not in requirements.lock: run python scripts/lock_dependencies.py"
        assert requirement.specifier.contains(pins[name], True), (
            f"requirements.lock pins {requirement.name}=={pins[name]}, "
            f"outside pyproject.toml's '{requirement.specifier}'"
        )


def test_lock_text_reads_back_and_drops_local_version_labels(tmp_path, monkeypatch):
    lock = importlib.import_module("hexnewton.lock")

    class Freeze:
        stdout = "torch==2.13.0+cpu\nnumpy==2.4.6\n-e /somewhere/hexnewton\nweird @ file:///x.whl\n"

    monkeypatch.setattr(lock.subprocess, "run", lambda *a, **k: Freeze())
    pins = lock.frozen(tmp_path / "python")
    assert pins == {"torch": "2.13.0", "numpy": "2.4.6"}
    path = tmp_path / "requirements.lock"
    path.write_text(lock.lock_text(pins))
    assert lock.read_lock(path) == pins
    assert path.read_text().splitlines()[-2:] == ["numpy==2.4.6", "torch==2.13.0"]
    assert lock.differences(pins, {**pins, "numpy": "2.5.0", "new": "1.0"}) == [
        "  new: not in the lock -> 1.0",
        "  numpy: 2.4.6 -> 2.5.0",
    ]


def test_ci_and_the_readme_install_from_the_lock():
    readme = (REPO / "README.md").read_text()
    ci = (REPO / ".ci" / "run").read_text()
    first_two = [line for line in readme.splitlines() if line.startswith("pip install")][:2]
    assert len(first_two) == 2 and all("-c requirements.lock" in line for line in first_two)
    assert "-c requirements.lock" in ci and "torch==2.13.0" in ci
