"""Property-based: any override of any config key, and any value of any script's own option, is accepted or refused
with a one-line ConfigError, never a traceback; an accepted config holds every ranged value inside its range, an
accepted option value its type and minimum."""

import json
import math

from conftest import USER_SCRIPTS, script_options
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf

from hexnewton.cli import parse_options
from hexnewton.config import CONFIG_KEYS, RANGES, Config, flatten, load_config
from hexnewton.errors import ConfigError

SCRIPTS = [s for s in USER_SCRIPTS if s != "lock_dependencies.py"]  # its check=true would run the test suite
SCRIPT_OPTIONS = [(script, option) for script in SCRIPTS for option in script_options(script)]

KEYS = sorted(flatten(OmegaConf.to_container(OmegaConf.structured(Config))))
VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**70), 2**70),
    st.booleans(),
    st.none(),
    st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=12),
    st.lists(st.floats(allow_nan=False, width=32), max_size=3),
)


def as_override(key: str, value) -> str:
    if isinstance(value, float) and not math.isfinite(value):
        text = "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    elif isinstance(value, str):
        text = value
    else:
        text = json.dumps(value)
    return f"{key}={text}"


@settings(max_examples=400, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(key=st.sampled_from(KEYS), value=VALUES)
def test_any_override_is_accepted_or_refused_in_one_line(key, value):
    override = as_override(key, value)
    try:
        cfg = load_config([override])
    except ConfigError as err:
        assert str(err) and "\n" not in str(err), override
        return
    for ranged, low, high, closed in RANGES:
        got = OmegaConf.select(cfg, ranged)
        if got is not None:
            assert math.isfinite(got) and (got >= low if closed else got > low) and got <= high, override


@settings(max_examples=400, deadline=None, derandomize=True)
@given(which=st.sampled_from(SCRIPT_OPTIONS), value=VALUES)
def test_any_script_option_value_is_accepted_typed_or_refused_in_one_line(which, value):
    script, option = which
    argument = as_override(option.name, value)
    required = [f"{o.name}=x" for _, o in SCRIPT_OPTIONS if _ == script and o.required and o.name != option.name]
    try:
        values, rest = parse_options([*required, argument], script_options(script), CONFIG_KEYS)
    except ConfigError as err:
        assert str(err) and "\n" not in str(err), (script, argument)
        return
    got = values[option.name]
    as_list = option.listed and option.kind in (int, float, bool)  # a list of them (a listed string stays one)
    assert rest == [] and all(isinstance(v, option.kind) for v in (got if as_list else [got])), (script, argument, got)
    assert not as_list or got, (script, argument, "a listed option parses to at least one value")
    if option.minimum is not None:
        assert all(v > option.minimum if option.above else v >= option.minimum for v in (got if as_list else [got]))
    if option.choices is not None:
        assert all(item in option.choices for item in (got.split(",") if option.listed else [got]))
