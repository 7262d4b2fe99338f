"""`lumiojax.ephemeris` against jplephem's own numpy evaluation of the same JPL files.

Epochs are drawn at random on a grid of 1/1024 day (84.375 s) so that the Julian date handed to
jplephem and the TDB seconds handed to lumiojax are the *same* number exactly: a float64 JD near
2.46e6 only resolves 40 µs, which at 30 km/s is 1.2 m, and would swamp the 1 mm comparison.
"""

import de421
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jplephem.daf import DAF
from jplephem.ephem import Ephemeris as OldStyleEphemeris
from jplephem.excerpter import write_excerpt
from jplephem.spk import SPK
from numpy.polynomial import chebyshev as npcheb

from lumiojax.ephemeris import Ephemeris, default_kernel_path
from lumiojax.time import tdb

# conftest.py imports lumiojax first, which turns on float64.

JD_J2000 = 2451545.0
DAY = 86400.0
GRID = 1024  # epochs per day of the random grid
JD_FIRST, JD_LAST = 2461649.5, 2462196.5  # 2027-09-01 .. 2029-03-01 (TDB, to within ~70 s)
N_EPOCHS = 1200

POS_TOL = 1e-6  # km  (1 mm)
VEL_TOL = 1e-9  # km/s
ANGLE_TOL = 1e-12  # rad
RATE_TOL = 1e-17  # rad/s  (8.6e-13 rad/day)

# Each case: (body, centre) for lumiojax, and the jplephem chain as signed (centre, target) pairs.
SSB_CHAINS = {
    "mercury": [(0, 1)],
    "venus": [(0, 2)],
    "emb": [(0, 3)],
    "mars": [(0, 4)],
    "jupiter": [(0, 5)],
    "saturn": [(0, 6)],
    "uranus": [(0, 7)],
    "neptune": [(0, 8)],
    "pluto": [(0, 9)],
    "sun": [(0, 10)],
    "earth": [(0, 3), (3, 399)],
    "moon": [(0, 3), (3, 301)],
    199: [(0, 1), (1, 199)],
    299: [(0, 2), (2, 299)],
    499: [(0, 4), (4, 499)],
}
CASES = [(body, "ssb", [(+1, p) for p in chain]) for body, chain in SSB_CHAINS.items()] + [
    ("moon", "earth", [(+1, (3, 301)), (-1, (3, 399))]),
    ("earth", "moon", [(+1, (3, 399)), (-1, (3, 301))]),
    ("sun", "earth", [(+1, (0, 10)), (-1, (0, 3)), (-1, (3, 399))]),
    ("moon", "emb", [(+1, (3, 301))]),
    ("mars", 399, [(+1, (0, 4)), (-1, (0, 3)), (-1, (3, 399))]),
    ("ssb", "moon", [(-1, (0, 3)), (-1, (3, 301))]),
    (301, 10, [(+1, (0, 3)), (+1, (3, 301)), (-1, (0, 10))]),
]


def _reference(kernel, chain, jd):
    """jplephem position [km] and velocity [km/s] along a signed chain of segments."""
    r = np.zeros((3, jd.size))
    v = np.zeros((3, jd.size))
    for sign, pair in chain:
        p, d = kernel[pair].compute_and_differentiate(jd)
        r += sign * p
        v += sign * d / DAY  # jplephem's rates are per day
    return r.T, v.T


@pytest.fixture(scope="module")
def kernel():
    k = SPK.open(default_kernel_path())
    yield k
    k.close()


@pytest.fixture(scope="module")
def epochs():
    k = np.random.default_rng(20270901).integers(0, int((JD_LAST - JD_FIRST) * GRID), N_EPOCHS)
    jd = JD_FIRST + k / GRID
    t = (jd - JD_J2000) * DAY
    # The grid makes both representations exact: check it rather than assume it.
    assert np.array_equal(JD_J2000 + t / DAY, jd)
    return jd, t


@pytest.fixture(scope="module")
def fns(eph):
    """Jitted, vmapped functions shared by the tests (compiled once per module)."""

    def states(t):
        return jnp.stack([eph.state(b, t, c) for b, c, _ in CASES])

    def positions(t):
        return jnp.stack([eph.position(b, t, c) for b, c, _ in CASES])

    return {
        # eqx.filter_jit re-raises an eqx.error_if failure as EquinoxRuntimeError.
        "states": eqx.filter_jit(jax.vmap(states)),
        "dpos_dt": eqx.filter_jit(jax.vmap(jax.jacfwd(positions))),
        "librations": jax.jit(
            jax.vmap(lambda t: jnp.stack([eph.libration_angles(t), eph.libration_rates(t)]))
        ),
        "libration_jacfwd": jax.jit(jax.vmap(jax.jacfwd(eph.libration_angles))),
    }


def test_metadata(eph):
    assert eph.kernel_name == "de421.bsp"
    assert eph.bodies == (
        "ssb", "mercury", "venus", "emb", "mars", "jupiter", "saturn", "uranus", "neptune",
        "pluto", "sun", "moon", "earth",
    )  # fmt: skip
    # The LUMIO period ± 30 days (of TDB seconds; TDB − UTC varies by ~1 ms over 30 days).
    assert abs(eph.t_start - tdb("2027-08-02T00:00:00")) < 1e-2
    assert abs(eph.t_stop - tdb("2029-03-31T00:00:00")) < 1e-2
    # Only the window's records are held: the Moon's 4-day records over 606 days.
    moon = next(s for s in eph.segments if (s.center, s.target) == (3, 301))
    assert (moon.n_records, moon.n_coef) == (153, 13)
    # All segments' records in one zero-padded array.
    assert eph.coef.dtype == jnp.float64 and eph.coef.shape[0] == len(eph.segments)
    assert eph.coef.shape[1:] == (max(s.n_records for s in eph.segments),
                                  max(s.n_coef for s in eph.segments), 6)
    k = eph.segments.index(moon)
    assert np.all(eph.coef[k, 153:] == 0) and np.all(eph.coef[k, :, 13:] == 0)
    assert eph.librations is not None and eph.librations.coef.shape == (77, 10, 3)


def test_states_match_jplephem(fns, kernel, epochs):
    jd, t = epochs
    y = np.asarray(fns["states"](jnp.asarray(t)))
    assert y.shape == (N_EPOCHS, len(CASES), 6)
    worst_r = worst_v = 0.0
    for i, (body, center, chain) in enumerate(CASES):
        r_ref, v_ref = _reference(kernel, chain, jd)
        dr = np.abs(y[:, i, :3] - r_ref).max()
        dv = np.abs(y[:, i, 3:] - v_ref).max()
        assert dr < POS_TOL, f"{body} about {center}: position off by {dr:.3e} km"
        assert dv < VEL_TOL, f"{body} about {center}: velocity off by {dv:.3e} km/s"
        worst_r, worst_v = max(worst_r, dr), max(worst_v, dv)
    print(f"\nmax |Δr| = {worst_r:.3e} km, max |Δv| = {worst_v:.3e} km/s over all bodies")


def test_jacfwd_is_velocity(fns, kernel, epochs, eph):
    jd, t = epochs
    J = np.asarray(fns["dpos_dt"](jnp.asarray(t)))  # (epochs, cases, 3)
    y = np.asarray(fns["states"](jnp.asarray(t)))
    worst = 0.0
    for i, (body, center, chain) in enumerate(CASES):
        _, v_ref = _reference(kernel, chain, jd)
        d = max(np.abs(J[:, i] - v_ref).max(), np.abs(J[:, i] - y[:, i, 3:]).max())
        assert d < VEL_TOL, f"{body} about {center}: d position/dt off by {d:.3e} km/s"
        worst = max(worst, d)
    print(f"\nmax |jacfwd(position) - velocity| = {worst:.3e} km/s")


def test_librations_match_jplephem(fns, epochs):
    jd, t = epochs
    old = OldStyleEphemeris(de421)
    angles_ref, rates_ref = old.position_and_velocity("librations", jd)
    out = np.asarray(fns["librations"](jnp.asarray(t)))
    da = np.abs(out[:, 0] - angles_ref.T).max(axis=0)
    dw = np.abs(out[:, 1] - rates_ref.T / DAY).max(axis=0)
    dj = np.abs(np.asarray(fns["libration_jacfwd"](jnp.asarray(t))) - rates_ref.T / DAY).max()
    print(f"\nmax |Δ(φ, θ, ψ)| = {da} rad, max |Δ rates| = {dw} rad/s, jacfwd {dj:.2e} rad/s")
    assert (da < ANGLE_TOL).all()
    assert (dw < RATE_TOL).all() and dj < RATE_TOL


def test_unbatched_calls_and_window_edges(eph, kernel):
    # A plain (un-jitted, un-vmapped) call, and the two window edges, which are not on the grid:
    # there jplephem gets t as JD 2451545 + t/86400 (rounding ~1e-7 s), so compare the slow
    # Moon-about-Earth vector (1 km/s → 0.1 mm).
    state = jax.jit(lambda t: eph.state("moon", t, "earth"))
    for t in (eph.t_start, eph.t_stop, float(tdb("2028-02-29T12:00:00"))):
        y = np.asarray(state(t))
        p1, v1 = kernel[3, 301].compute_and_differentiate(JD_J2000, t / DAY)
        p2, v2 = kernel[3, 399].compute_and_differentiate(JD_J2000, t / DAY)
        np.testing.assert_allclose(y[:3], p1 - p2, rtol=0, atol=POS_TOL)
        np.testing.assert_allclose(y[3:], (v1 - v2) / DAY, rtol=0, atol=VEL_TOL)
    # One eager call of each public method (no jit, no vmap).
    y = np.asarray(eph.state("moon", t, "earth"))
    np.testing.assert_allclose(y[:3], p1 - p2, rtol=0, atol=POS_TOL)
    np.testing.assert_array_equal(eph.position("moon", t, "earth"), y[:3])
    np.testing.assert_array_equal(eph.velocity("moon", t, "earth"), y[3:])


def test_vmap_over_a_batch_of_batches(eph, kernel, epochs):
    jd, t = epochs
    f = jax.jit(jax.vmap(jax.vmap(lambda t: eph.position("earth", t))))
    r = np.asarray(f(jnp.asarray(t[:600]).reshape(20, 30)))
    r_ref, _ = _reference(kernel, [(1, (0, 3)), (1, (3, 399))], jd[:600])
    assert r.shape == (20, 30, 3)
    np.testing.assert_allclose(r.reshape(600, 3), r_ref, rtol=0, atol=POS_TOL)



#: The bodies a force model about the Earth asks for together (`Dynamics.accelerations`).
ABOUT_EARTH = ("moon", "sun", "mercury", "venus", "mars", "jupiter", "saturn", "uranus",
               "neptune", "earth")


def test_several_bodies_at_once(eph, kernel, epochs):
    # `positions` / `states` evaluate each segment of the union of the chains once: against
    # jplephem, and bit for bit against one `state` call per body.
    jd, t = epochs
    ts = jnp.asarray(t[:300])
    many = eqx.filter_jit(jax.vmap(lambda t: eph.states(ABOUT_EARTH, t, "earth")))(ts)
    pos = eqx.filter_jit(jax.vmap(lambda t: eph.positions(ABOUT_EARTH, t, "earth")))(ts)
    one = eqx.filter_jit(jax.vmap(
        lambda t: jnp.stack([eph.state(b, t, "earth") for b in ABOUT_EARTH])))(ts)
    assert many.shape == (300, len(ABOUT_EARTH), 6)
    np.testing.assert_array_equal(many, one)
    np.testing.assert_array_equal(pos, one[..., :3])
    earth = [(-1, (0, 3)), (-1, (3, 399))]
    chains = {"moon": [(1, (0, 3)), (1, (3, 301))], "sun": [(1, (0, 10))],
              "mercury": [(1, (0, 1))], "neptune": [(1, (0, 8))]}
    for name, chain in chains.items():
        r_ref, v_ref = _reference(kernel, chain + earth, jd[:300])
        i = ABOUT_EARTH.index(name)
        np.testing.assert_allclose(many[:, i, :3], r_ref, rtol=0, atol=POS_TOL)
        np.testing.assert_allclose(many[:, i, 3:], v_ref, rtol=0, atol=VEL_TOL)
    assert np.all(many[:, -1] == 0)  # the centre itself
    with pytest.raises(ValueError, match="unknown body 'vulcan'"):
        eph.positions(("moon", "vulcan"), float(t[0]), "earth")

# -- error paths --------------------------------------------------------------------------------

WINDOW_MSG = r"epoch outside the loaded ephemeris window \[870436869\.183, 922881669\.185\] s TDB"
WINDOW_UTC = r"2027-08-02T00:00:00 \.\. 2029-03-31T00:00:00 UTC"


@pytest.mark.parametrize("offset", [-1.0, +1.0])
def test_epoch_outside_window(eph, offset):
    t = eph.t_start - 1.0 if offset < 0 else eph.t_stop + 1.0
    with pytest.raises(eqx.EquinoxRuntimeError, match=WINDOW_MSG + r".*" + WINDOW_UTC):
        eph.position("moon", t, "earth")
    with pytest.raises(eqx.EquinoxRuntimeError, match="build the Ephemeris with a window"):
        eph.libration_angles(t)


def test_epoch_outside_window_under_jit_vmap(fns, eph, epochs):
    _, t = epochs
    # Same shape as the accuracy tests, so the compiled functions are reused.
    bad = jnp.asarray(t).at[5].set(eph.t_stop + 86400.0)
    with pytest.raises(eqx.EquinoxRuntimeError, match=WINDOW_MSG):
        fns["states"](bad).block_until_ready()
    with pytest.raises(eqx.EquinoxRuntimeError, match=WINDOW_MSG):
        fns["dpos_dt"](bad).block_until_ready()
    with pytest.raises(eqx.EquinoxRuntimeError, match="or not finite"):
        fns["states"](bad.at[5].set(jnp.nan)).block_until_ready()
    # Under plain jax.jit the same check surfaces through XLA's callback machinery, as a
    # RuntimeError or (depending on the dispatch path) a ValueError, with the message intact.
    with pytest.raises((RuntimeError, ValueError), match=WINDOW_MSG):
        fns["librations"](bad).block_until_ready()


@pytest.mark.parametrize("body", ["phobos", 401, 3.0])
def test_unknown_body(eph, body):
    with pytest.raises(ValueError, match=r"unknown body .* known bodies are ssb, mercury, venus"):
        eph.position(body, eph.t_start)
    with pytest.raises(ValueError, match=r"unknown body"):
        eph.state("moon", eph.t_start, center=body)


def test_batched_epoch_is_rejected(eph):
    with pytest.raises(ValueError, match="use jax.vmap"):
        eph.position("moon", jnp.array([eph.t_start, eph.t_stop]))


def test_window_outside_kernel():
    with pytest.raises(ValueError, match=r"not covered by de421\.bsp.*spans"):
        Ephemeris.from_kernel(default_kernel_path(), "2060-01-01T00:00:00", "2061-01-01T00:00:00")
    with pytest.raises(ValueError, match=r"not covered by de421\.bsp"):
        Ephemeris.default(t_start="1890-01-01T00:00:00")
    with pytest.raises(ValueError, match="empty ephemeris window"):
        Ephemeris.default(t_start="2028-01-02T00:00:00", t_stop="2028-01-01T00:00:00")


def test_no_librations():
    e = Ephemeris.from_kernel(
        default_kernel_path(), "2028-01-01T00:00:00", "2028-01-10T00:00:00", librations=None
    )
    assert e.librations is None
    with pytest.raises(ValueError, match="has no lunar libration angles"):
        e.libration_angles(e.t_start)
    with pytest.raises(ValueError, match="has no lunar libration angles"):
        e.libration_rates(e.t_start)
    with pytest.raises(ValueError, match="librations=.* is not understood"):
        Ephemeris.from_kernel(default_kernel_path(), e.t_start, e.t_stop, librations=42)


# -- a second kernel: a DE421 excerpt with a type 3 Moon segment ---------------------------------

T3_JD = (2461665.5, 2461705.5)  # 2027-09-17 .. 2027-10-27


@pytest.fixture(scope="module")
def type3_kernel(tmp_path_factory):
    """An excerpt of DE421 (EMB, Earth) plus the Moon rewritten as an SPK type 3 segment.

    Type 3 records carry position and velocity series; the velocity series here is the exact
    Chebyshev derivative (numpy.polynomial.chebyshev.chebder) of DE421's position series.
    """
    path = tmp_path_factory.mktemp("spk") / "de421_type3_excerpt.bsp"
    src = SPK.open(default_kernel_path())
    keep = {(0, 3), (3, 399)}
    summaries = [(n, v) for n, v in src.daf.summaries() if (v[3], v[2]) in keep]
    with open(path, "w+b") as f:
        write_excerpt(src, f, T3_JD[0], T3_JD[1], summaries)
        init, intlen, c = src[3, 301]._data  # (coef, comp, record), highest degree first
        c = np.asarray(c)[::-1]
        s0, s1 = [(jd - JD_J2000) * DAY for jd in T3_JD]
        i, j = int((s0 - init) // intlen), int((s1 - init) // intlen) + 1
        ncoef = c.shape[0]
        records = []
        for r in range(i, j):
            pos = c[:, :, r].T  # (comp, coef)
            vel = np.zeros_like(pos)
            vel[:, :-1] = npcheb.chebder(pos, axis=1) / (intlen / 2)
            mid = init + (r + 0.5) * intlen
            records.append(np.concatenate([[mid, intlen / 2], pos.ravel(), vel.ravel()]))
        footer = [init + i * intlen, intlen, 2 + 6 * ncoef, j - i]
        array = np.concatenate(records + [footer])
        DAF(f).add_array(b"DE-0421LE-0421", (s0, s1, 301, 3, 1, 3), array)
    src.close()
    k = SPK.open(str(path))
    assert k[3, 301].data_type == 3
    yield str(path), k
    k.close()


def test_type3_segment(type3_kernel):
    path, k = type3_kernel
    e = Ephemeris.from_kernel(path, "2027-09-20T00:00:00", "2027-10-20T00:00:00")
    assert set(e.bodies) == {"ssb", "emb", "moon", "earth"}
    assert e.librations is not None  # a DE421 excerpt pairs with DE421's librations ("auto")
    kk = np.arange(0, 28 * GRID, 37)
    jd = 2461670.5 + kk / GRID  # 2027-09-22 + 0..28 d
    t = (jd - JD_J2000) * DAY
    y = np.asarray(jax.jit(jax.vmap(lambda t: e.state("moon", t, "earth")))(jnp.asarray(t)))
    m, m_dot = k[3, 301].compute_and_differentiate(jd)  # type 3: 6 components [km, km/s]
    ea, ea_dot = k[3, 399].compute_and_differentiate(jd)
    np.testing.assert_allclose(y[:, :3], (m[:3] - ea).T, rtol=0, atol=POS_TOL)
    np.testing.assert_allclose(y[:, 3:], (m[3:] - ea_dot / DAY).T, rtol=0, atol=VEL_TOL)
    with pytest.raises(ValueError, match=r"not covered by de421_type3_excerpt\.bsp"):
        Ephemeris.from_kernel(path, "2027-09-20T00:00:00", "2027-12-01T00:00:00")
