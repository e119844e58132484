"""Shared command-line handling: ``key=value`` arguments in, one-line errors and exit codes out."""

from __future__ import annotations

import sys
from collections.abc import Callable

from hexnewton.errors import ConfigError, TrainingDiverged


def run_cli(main: Callable[[list[str]], int | None]) -> None:
    """Call ``main(argv)``; a :class:`ConfigError` becomes ``error: ...`` on stderr and exit code 2. ``--help`` or
    ``-h`` prints the script's docstring (its usage) instead."""
    if any(arg in ("--help", "-h") for arg in sys.argv[1:]):
        print((sys.modules["__main__"].__doc__ or "").strip() or f"usage: {sys.argv[0]} key=value ...")
        sys.exit(0)
    try:
        code = main(sys.argv[1:])
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    except TrainingDiverged as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(3)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
    sys.exit(code or 0)


def split_script_args(argv: list[str], script_keys: dict[str, object]) -> tuple[dict[str, str], list[str]]:
    """Separate a script's own ``key=value`` arguments (``script_keys`` with defaults) from config overrides."""
    own = {key: str(value) for key, value in script_keys.items() if value is not None}
    rest = []
    for item in argv:
        key = item.split("=", 1)[0]
        if key in script_keys:
            if "=" not in item:
                raise ConfigError(f"argument '{item}' is not key=value")
            own[key] = item.split("=", 1)[1]
        else:
            rest.append(item)
    return own, rest


def bool_arg(own: dict[str, str], key: str) -> bool:
    """A script's own ``key=true|false`` argument from :func:`split_script_args`; any other value is refused."""
    value = own[key].lower()
    if value not in ("true", "false"):
        raise ConfigError(f"{key} must be true or false, not '{own[key]}'")
    return value == "true"


def package_versions() -> dict[str, str]:
    """Installed versions of the packages a measurement depends on (recorded with benchmark and study results)."""
    import importlib.metadata as md

    return {name: md.version(name) for name in ("newton", "warp-lang", "mujoco-warp", "rsl-rl-lib", "torch")}
