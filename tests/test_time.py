"""Time conversions against astropy and exact calendar facts."""

import astropy.units as u
import numpy as np
import pytest
from astropy.time import Time

import lumiojax
from lumiojax import time as ljt


def test_x64_enabled_at_import():
    import jax
    import jax.numpy as jnp

    assert lumiojax is not None
    assert jax.config.jax_enable_x64
    assert jnp.zeros(1).dtype == jnp.float64


def test_j2000_is_zero():
    # J2000.0 is defined as 2000-01-01 12:00:00 TDB (≈ TT): independent of our code.
    assert ljt.tdb(Time("2000-01-01T12:00:00", scale="tdb")) == 0.0
    # The same instant in UTC is 64.184 s earlier on the TT clock (TAI-UTC = 32 s,
    # TT-TAI = 32.184 s);
    # TDB-TT is a millisecond-level periodic term.
    t = ljt.tdb("2000-01-01T11:58:55.816")
    assert abs(t) < 2e-3


def test_known_epoch_offset():
    # 2028-01-01T00:00:00 UTC: 28 years of days from J2000 noon + leap-second offset (TAI-UTC = 37 s
    # since 2017) + 32.184 s (TT-TAI). TDB-TT < 2 ms.
    days = ((np.datetime64("2028-01-01T00:00:00") - np.datetime64("2000-01-01T12:00:00"))
            / np.timedelta64(1, "s"))
    expected = days + 37.0 + 32.184
    assert abs(ljt.tdb("2028-01-01T00:00:00") - expected) < 2e-3


def test_round_trip_microsecond():
    rng = np.random.default_rng(0)
    base = Time("2027-09-01T00:00:00", scale="utc")
    offs = rng.uniform(0.0, 548.0, 200)  # days through 2029-03
    epochs = base + offs * u.day
    iso = epochs.utc.isot
    t = ljt.tdb(list(iso))
    back = Time(list(ljt.utc_iso(t, precision=9)), scale="utc")
    err = np.abs((back - Time(list(iso), scale="utc")).to_value("s"))
    assert err.max() < 1e-6
    # And TDB seconds -> Time -> TDB seconds is exact to float64 rounding.
    t2 = ljt.tdb(ljt.to_time(t))
    assert np.max(np.abs(t2 - t)) < 1e-6


def test_bad_inputs():
    with pytest.raises(ValueError, match="could not parse"):
        ljt.tdb("not a date")
    with pytest.raises(TypeError, match="numbers are ambiguous"):
        ljt.tdb(12345.0)
