"""dgeo_graph.units: angle conversions and the (-half turn, +half turn] wrap."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dgeo_graph import units

ATOL_GON = 1e-9  # wrap arithmetic on values up to ~1e4 gon


def test_full_turn_in_every_unit():
    assert units.to_rad(400.0, "gon") == pytest.approx(2 * np.pi, abs=1e-15)
    assert units.to_rad(360.0, "deg") == pytest.approx(2 * np.pi, abs=1e-15)
    assert units.from_rad(np.pi / 2, "gon") == pytest.approx(100.0, abs=1e-12)
    assert units.convert(100.0, "gon", "deg") == pytest.approx(90.0, abs=1e-12)
    assert units.convert(1.0, "gon", "deg") == pytest.approx(0.9, abs=1e-15)


def test_arrays_keep_their_shape():
    a = np.arange(6.0).reshape(2, 3)
    assert units.to_rad(a, "deg").shape == (2, 3)
    assert units.wrap(a, "gon").shape == (2, 3)
    assert np.ndim(units.wrap(5.0, "gon")) == 0


def test_unknown_unit_is_an_error_that_names_it():
    with pytest.raises(ValueError, match="'grad'"):
        units.to_rad(1.0, "grad")
    with pytest.raises(ValueError, match="'grad'"):
        units.wrap(1.0, "grad")


@pytest.mark.parametrize(
    "value, expected",
    [
        (200.0, 200.0),
        (-200.0, 200.0),
        (600.0, 200.0),
        (-600.0, 200.0),
        (0.0, 0.0),
        (399.0, -1.0),
        (-399.0, 1.0),
        (199.5, 199.5),
        (-199.5, -199.5),
        (200.5, -199.5),
    ],
)
def test_wrap_gon_half_open_interval(value, expected):
    assert float(units.wrap(value, "gon")) == pytest.approx(expected, abs=ATOL_GON)


def test_plus_half_turn_stays_plus_half_turn_in_every_unit():
    for unit, half in (("gon", 200.0), ("deg", 180.0), ("rad", np.pi)):
        assert float(units.wrap(half, unit)) == half
        assert float(units.wrap(-half, unit)) == half
        assert float(units.wrap(3 * half, unit)) == half


@settings(deadline=None, max_examples=300)
@given(st.floats(-1e4, 1e4, allow_nan=False), st.sampled_from(["gon", "deg", "rad"]))
def test_wrap_lands_in_interval_and_differs_by_whole_turns(value, unit):
    half = units.HALF_TURN[unit]
    w = float(units.wrap(value, unit))
    assert -half < w <= half
    turns = (value - w) / (2 * half)
    assert turns == pytest.approx(round(turns), abs=1e-9)
    assert float(units.wrap(w, unit)) == pytest.approx(w, abs=1e-12 * half)
