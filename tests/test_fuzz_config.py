"""Property-based: any override of any config key is accepted or refused with a one-line ConfigError, never a
traceback; an accepted config holds every ranged value inside its range."""

import json
import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf

from hexnewton.config import RANGES, Config, flatten, load_config
from hexnewton.errors import ConfigError

KEYS = sorted(flatten(OmegaConf.to_container(OmegaConf.structured(Config))))
VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-(2**70), 2**70), st.booleans(), st.none(),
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
