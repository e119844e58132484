"""A user's own code, named on the command line: ``plugins=<module or .py file or folder>[,...]``.

A plugin registers what it adds when it is imported (a terrain with ``hexnewton.sim.terrains.register_terrain``, say); a
folder's ``*.py`` files are imported in name order and its ``*.yaml`` files are tasks that ``task=<file name>`` finds
beside the repository's ``tasks/``. Plugins are imported before the config resolves and stored in it as absolute
paths (or module names), so play and evaluate of a checkpoint trained with them import them again from any
directory.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import sys
from pathlib import Path

from hexnewton.errors import ConfigError


def resolve_plugin(plugin: str) -> str:
    """``plugin`` as it is stored: a ``.py`` file or a folder as an absolute path (relative ones are taken from the
    working directory), a module name as it is."""
    path = Path(plugin).expanduser()
    if plugin.endswith(".py") or path.is_dir() or "/" in plugin:
        if not path.exists():
            raise ConfigError(f"plugins={plugin}: no such file or folder (a path is relative to the working directory)")
        return str(path.resolve())
    return plugin


def plugin_names(value) -> list[str]:
    """The plugins a ``plugins=`` value names (``a,b`` or ``[a,b]`` as text, or a sequence such as a parsed YAML
    list), each resolved (:func:`resolve_plugin`) and named once."""
    items = value.strip("[]").split(",") if isinstance(value, str) else list(value)
    return with_plugins([], [resolve_plugin(str(p).strip()) for p in items if str(p).strip()])


def with_plugins(plugins: list[str], more: list[str]) -> list[str]:
    """``plugins`` followed by those of ``more`` they do not hold yet, in order."""
    return list(dict.fromkeys([*plugins, *more]))


def task_folders(plugins: list[str]) -> list[Path]:
    """The plugin folders, where ``task=<name>`` looks for ``<name>.yaml`` after the repository's tasks/."""
    return [Path(p) for p in plugins if Path(p).is_dir()]


def import_plugins(plugins: list[str], option: str = "plugins") -> None:
    """Import every plugin of ``plugins`` (see the module's docstring) once per process; a plugin that cannot be
    imported is named in one line with the first line of its error."""
    for plugin in plugins:
        path = Path(plugin)
        if path.is_dir():
            for file in sorted(path.glob("*.py")):
                import_plugin(str(file.resolve()), option)
        else:
            import_plugin(plugin, option)


def import_plugin(plugin: str, option: str = "plugins") -> None:
    """Import one module (a dotted name on the Python path) or ``.py`` file (relative to the working directory) once
    per process; ``option`` names the setting it came from in the one-line error of one that cannot be imported."""
    path = Path(plugin).resolve() if plugin.endswith(".py") else None
    key = f"hexnewton_plugins.{path.stem}_{hashlib.sha1(str(path).encode()).hexdigest()[:8]}" if path else plugin
    if key in sys.modules:
        return
    shown = plugin if plugin.isprintable() else repr(plugin)  # a name with a line break, say, stays on one line
    if path is not None and not path.is_file():
        raise ConfigError(f"{option}={shown}: no such file (a path is relative to the working directory)")
    try:
        if path is None:
            importlib.import_module(plugin)
        else:
            spec = importlib.util.spec_from_file_location(key, path)
            loaded = importlib.util.module_from_spec(spec)
            sys.modules[key] = loaded
            spec.loader.exec_module(loaded)
    except Exception as err:  # noqa: BLE001 - whatever the user's module raises: said in one line
        sys.modules.pop(key, None)
        first = str(err).splitlines()[0][:160] if str(err) else ""
        raise ConfigError(f"{option}={shown} cannot be imported ({type(err).__name__}: {first})") from None
