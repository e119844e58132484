"""Shared command-line handling: ``key=value`` arguments in, one-line errors and exit codes out.

Every script declares its own arguments as :class:`Option` s (name, type, default, what it is); :func:`parse_options`
reads them typed and checked before any work, hands the dotted config overrides (``env.terrain.friction=2``) on, and
refuses anything else with the nearest valid names. ``--help`` lists the options; this module imports nothing heavy,
so help and argument errors come back at once."""

from __future__ import annotations

import difflib
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, replace

from hexnewton.errors import ConfigError, TrainingDiverged

TRUE_WORDS, FALSE_WORDS = ("true", "yes", "1", "on"), ("false", "no", "0", "off")


@dataclass(frozen=True)
class Option:
    """One ``name=value`` argument of a script. ``kind``: str, int, float or bool (true/false). ``default`` None: unset
    unless given (``required``: must be given). ``minimum``: the smallest accepted number (``above``: strictly
    above it). ``choices``: the accepted texts (of a comma-separated list where ``listed``)."""

    name: str
    kind: type
    default: object
    help: str
    required: bool = False
    minimum: float | None = None
    above: bool = False
    choices: tuple[str, ...] | None = None
    listed: bool = False

    def parse(self, text: str) -> object:
        """The value ``text`` gives this option, or a ConfigError saying what is accepted. A ``listed`` option of
        numbers or truth values gives the list of them; of texts, the text as given (each item checked against
        ``choices``)."""
        if self.listed and self.kind in (int, float, bool):
            return [replace(self, listed=False).parse(item) for item in text.split(",")]
        if self.kind is bool:
            if text.lower() in TRUE_WORDS or text.lower() in FALSE_WORDS:
                return text.lower() in TRUE_WORDS
            raise ConfigError(f"{self.name} must be true or false, not {text!r}")
        if self.kind in (int, float):
            try:
                value = int(text) if self.kind is int else float(text)
            except ValueError:
                raise ConfigError(
                    f"{self.name} must be {'an integer' if self.kind is int else 'a number'}, not {text!r}"
                ) from None
            if not math.isfinite(value):
                raise ConfigError(f"{self.name} must be a finite number, not {text!r}")
            if self.minimum is not None and (value <= self.minimum if self.above else value < self.minimum):
                raise ConfigError(f"{self.name} must be {'>' if self.above else '>='} {self.minimum:g}, not {value:g}")
            return value
        if self.choices is not None:
            for item in text.split(",") if self.listed else [text]:
                if item not in self.choices:
                    raise ConfigError(
                        f"{self.name}: unknown {item!r}{_nearest(item, self.choices)}; accepted: "
                        f"{', '.join(self.choices)}"
                    )
        return text


def _nearest(word: str, names) -> str:
    """ " (did you mean 'x'?)" for the names closest to ``word``, whole or by their last dotted part, or ""."""
    names = list(dict.fromkeys(names))
    close = difflib.get_close_matches(word, names, n=2, cutoff=0.6)
    if not close:
        by_last = {name.rsplit(".", 1)[-1]: name for name in names if "." in name}
        close = [by_last[m] for m in difflib.get_close_matches(word, list(by_last), n=2, cutoff=0.6)]
    return f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""


def parse_options(argv: list[str], options: list[Option], config_keys: tuple[str, ...] = ()) -> tuple[dict, list[str]]:
    """The script's own arguments, typed and checked (every option present, None where unset and without default),
    and the rest: config overrides, whose first key part must be one of ``config_keys`` (none: the script takes no
    overrides; the config checks them further). Anything else is refused, naming the nearest options or config keys."""
    by_name = {o.name: o for o in options}
    values = {o.name: o.default for o in options}
    rest = []
    for item in argv:
        if "=" not in item:
            raise ConfigError(f"argument {item!r} is not key=value (see --help)")
        key, text = item.split("=", 1)
        if key in by_name:
            values[key] = by_name[key].parse(text)
        elif key.split(".")[0] in config_keys:
            rest.append(item)
        else:
            extra = " and config overrides such as env.terrain.friction=2" if config_keys else ""
            known = [*by_name, *config_keys, *(_config_names() if config_keys else [])]
            raise ConfigError(
                f"unknown argument {key!r}{_nearest(key, known)}; accepted: {', '.join(by_name)}{extra} (see --help)"
            )
    for o in options:
        if o.required and values[o.name] is None:
            raise ConfigError(f"{o.name}=... is required ({o.help})")
    return values, rest


def _config_names() -> list[str]:
    from hexnewton.config import config_names

    return config_names()


def options_help(options: list[Option]) -> str:
    """The options as --help lists them: name, type, default, what it is."""
    lines = ["options (name=value):"]
    width = max(len(o.name) for o in options) + 2
    for o in options:
        kind = (
            "true|false"
            if o.kind is bool
            else ("|".join(o.choices) if o.choices and not o.listed and len(o.choices) <= 4 else o.kind.__name__)
        )
        if o.listed:
            kind = f"{kind},..." if not o.choices else f"comma-separated of {', '.join(o.choices)}"
        shown = ",".join(str(v) for v in o.default) if isinstance(o.default, (list, tuple)) else o.default
        default = (
            "required"
            if o.required
            else (
                "unset"
                if o.default is None
                else 'default ""'
                if o.default == ""
                else f"default {str(shown).lower() if o.kind is bool else shown}"
            )
        )
        lines.append(f"  {o.name:<{width}}{kind} ({default}): {o.help}")
    return "\n".join(lines)


def _help_if_asked(doc: str | None, options: list[Option] | None, config: bool) -> None:
    """Print the usage and exit if the command line asks for ``--help`` / ``-h``."""
    if not any(arg in ("--help", "-h") for arg in sys.argv[1:]):
        return
    parts = [(doc or "").strip() or f"usage: {sys.argv[0]} key=value ..."]
    if options:
        parts.append(options_help(options))
    if config:
        from hexnewton.config import config_help

        parts.append(config_help())
    print("\n\n".join(parts))
    sys.exit(0)


def help_if_asked(
    module_name: str,
    doc: str | None,
    options: list[Option] | None = None,
    config: bool = False,
    overrides: bool | None = None,
) -> None:
    """Called at the top of a script, before its heavy imports: print the script's usage (``doc``, its ``options``
    and, with ``config``, every config key) and exit if its command line asks for ``--help`` / ``-h``; else check the
    command line against ``options`` (and the config keys, if the script takes config ``overrides``; by default when
    ``config``) and exit with its one-line error (code 2) if it is wrong, so a misspelt option is said at once, not
    after seconds of imports. Does nothing in a script imported as a module (``module_name`` not ``__main__``)."""
    if module_name != "__main__":
        return
    _help_if_asked(doc, options, config)
    if options is None:
        return
    takes_overrides = config if overrides is None else overrides
    config_keys: tuple[str, ...] = ()
    if takes_overrides:
        from hexnewton.config import CONFIG_KEYS

        config_keys = CONFIG_KEYS
    try:
        parse_options(sys.argv[1:], options, config_keys)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


def run_cli(main: Callable[[list[str]], int | None], options: list[Option] | None = None, config: bool = False) -> None:
    """Call ``main(argv)``; a :class:`ConfigError` becomes ``error: ...`` on stderr and exit code 2. ``--help`` or
    ``-h`` prints the script's usage instead (:func:`help_if_asked`)."""
    _help_if_asked(sys.modules["__main__"].__doc__, options, config)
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


def package_versions() -> dict[str, str]:
    """Installed versions of the packages a measurement depends on (recorded with benchmark and study results)."""
    import importlib.metadata as md

    return {name: md.version(name) for name in ("newton", "warp-lang", "mujoco-warp", "rsl-rl-lib", "torch")}
