"""Hypothesis settings and value strategies the property modules share
(imported, never collected)."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st


def fast(examples: int):
    """Reproducible (derandomized, no example database) and without per-example deadlines."""
    return settings(
        max_examples=examples,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    )


def tiers(many: int, few: int = 4):
    """Run a property twice: `few` examples in the fast tier, `many` in the full run
    (marked slow)."""
    return pytest.mark.parametrize(
        "examples",
        [
            pytest.param(few, id=f"{few}-examples"),
            pytest.param(many, id=f"{many}-examples", marks=pytest.mark.slow),
        ],
    )


SCALARS = (
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True)
    | st.text(max_size=12)
)
JSON = st.recursive(
    SCALARS,
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=5,
)
