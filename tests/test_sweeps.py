"""Fast sweeps on stored Jacobians: `ArcSensitivity`'s stored-information paths, its mapping,
`sweep_arc`.

One short arc (the construction of `tests/test_study.py`'s `arc` fixture). The paths that
reduce the radiometric rows once — ``"whitened"`` (the occultation rows in the basis where the
radiometric information is the identity, the default), ``"sqrt"`` (square-root information
update) and ``"gram"`` (normal equations, Cholesky) — are checked against the QR path
(`batch_covariance` on the whole whitened H) and against `analyse_arc` (`covariance_analysis`:
its own column selection, 6 × 6 mapping and RTN rotation); the sub-grid average against the
trapezoidal rule (numpy) on `analyse_arc`'s σ(t); gradients against central differences.
"""

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import QUICK

from lumiojax.study import (
    OCCULTATION,
    ArcSensitivity,
    analyse_arc,
    arc_noise,
    arc_parameters,
    arc_sensitivity,
    sweep_arc,
)

_CFG = QUICK
#: (timing noise [s], shape sigma [km]): nominal, and the extremes of both.
SETTINGS = ((1.0, 0.1), (1e-3, 1e-4), (100.0, 10.0), (1e-3, 10.0), (100.0, 1e-4), (0.1, 0.01))
SCENARIOS = ("radiometric", "radiometric+occultations")


@pytest.fixture(scope="module")
def J(study_arc):
    # tests/conftest.py's synthetic arc, as tests/test_study.py's `arc` (one construction and one
    # compilation for both): 40,000 km out of the Earth–Moon line at the L2 distance, so the
    # Earth stays clear of the camera boresight and occultations are visible.
    J = study_arc[1]
    assert int(np.sum((J.kind == OCCULTATION) & J.mask)) > 0
    return J


@pytest.fixture(scope="module")
def analysed(J):
    return analyse_arc(J, _CFG)


@eqx.filter_jit
def _call(model, a, b):
    return model(a, b)


def _sweep_many(model):
    st, ss = (np.array(x) for x in zip(*SETTINGS))
    return sweep_arc(model, st, ss, shard=False)


@pytest.mark.slow
@pytest.mark.parametrize("shape_model", ["limb", "radius"])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_stored_information_paths_equal_qr(J, scenario, shape_model):
    cfg = dataclasses.replace(_CFG, shape_model=shape_model)
    qr = _sweep_many(arc_sensitivity(J, cfg, scenario, method="qr"))
    assert np.all(np.isfinite(qr)) and np.all(qr > 0)
    for method in ("whitened", "sqrt", "gram"):
        got = _sweep_many(arc_sensitivity(J, cfg, scenario, method=method))
        print(f"{scenario}, {shape_model}, {method}: max |{method}/qr - 1| = "
              f"{np.max(np.abs(got / qr - 1)):.2e} over {len(SETTINGS)} settings; "
              f"sigma R/T/N [m] at 1e-3 s: {got[1] * 1e3}")
        np.testing.assert_allclose(got, qr, rtol=1e-8)
    if scenario == "radiometric":
        # No occultation row: the settings change nothing.
        np.testing.assert_allclose(qr, np.broadcast_to(qr[0], qr.shape), rtol=1e-12)


@pytest.mark.slow
def test_consider_radius_equals_qr(J):
    # The one-radius model with the radius moved to consider: a call rescales its column.
    ps = arc_parameters(J, dataclasses.replace(_CFG, shape_model="radius"))
    ps = ps.with_role("moon_radius", "consider")
    noise = arc_noise(J, _CFG)
    qr = _sweep_many(ArcSensitivity(J, ps, noise, method="qr"))
    for method in ("whitened", "sqrt"):
        got = _sweep_many(ArcSensitivity(J, ps, noise, method=method))
        err = np.max(np.abs(got / qr - 1))
        print(f"consider radius, {method}: max |{method}/qr - 1| = {err:.2e}")
        np.testing.assert_allclose(got, qr, rtol=1e-8)
    # The radius sigma matters: the σ differ between its extreme settings (same timing noise).
    assert not np.allclose(qr[1], qr[3], rtol=1e-6)


@pytest.mark.slow
def test_whitened_map_drops_only_zero_columns(J):
    # The columns each block of epochs leaves out of the map are exactly zero there, and the
    # causal ordering (latest stochastic batch first) does leave some out.
    model = arc_sensitivity(J, _CFG)
    psi = np.asarray(model.wh_phi)
    assert model.wh_blocks[0][0] == 0 and model.wh_blocks[-1][1] == psi.shape[0]
    assert all(a[1] == b[0] for a, b in zip(model.wh_blocks, model.wh_blocks[1:]))
    for e0, e1, c0 in model.wh_blocks:
        assert np.all(psi[e0:e1, :, :c0] == 0)
    assert max(c0 for _, _, c0 in model.wh_blocks) > 0


@pytest.mark.slow
def test_nominal_equals_covariance_analysis(J, analysed):
    ref = np.asarray(analysed.average)[:, :3]
    for k, scenario in enumerate(SCENARIOS):
        model = arc_sensitivity(J, _CFG, scenario)
        assert model.method == "whitened"
        got = np.asarray(_call(model, 1.0, 0.1))
        print(f"{scenario}: {got * 1e3} m, rel. diff {np.max(np.abs(got / ref[k] - 1)):.1e}")
        np.testing.assert_allclose(got, ref[k], rtol=1e-8)


@pytest.mark.slow
@pytest.mark.parametrize("stride", [6, 7])
def test_grid_stride_is_the_trapezoid_on_the_sub_grid(J, analysed, stride):
    # Independent: analyse_arc's σ(t) on the full grid, sampled every `stride` epochs plus the
    # last one, averaged with numpy's trapezoidal rule.
    res = analysed
    ts, sig = np.asarray(res.ts), np.asarray(res.sigma_rtn)[1, :, :3]
    g = np.unique(np.append(np.arange(0, ts.size, stride), ts.size - 1))
    want = np.trapezoid(sig[g], ts[g], axis=0) / (ts[g][-1] - ts[g][0])
    model = arc_sensitivity(J, _CFG, grid_stride=stride)
    assert model.ts.shape == (g.size,) and float(model.ts[-1]) == ts[-1]
    got = np.asarray(_call(model, 1.0, 0.1))
    full = np.asarray(res.average)[1, :3]
    print(f"stride {stride}: {g.size} epochs, {got * 1e3} m; vs the full grid "
          f"{np.max(np.abs(got / full - 1)):.2e}")
    np.testing.assert_allclose(got, want, rtol=1e-8)


@pytest.mark.slow
def test_sweep_equals_calls(J):
    rng = np.random.default_rng(7)
    st, ss = 10 ** rng.uniform(-2, 2, 7), 10 ** rng.uniform(-4, 0, 7)
    model = arc_sensitivity(J, _CFG)
    one = np.stack([np.asarray(_call(model, a, b)) for a, b in zip(st, ss)])
    # Chunks of 3 (the last padded), from the Jacobians (with their parameter set and noise)
    # and from a built model.
    kw = dict(parameters=arc_parameters(J, _CFG), sigma_obs=arc_noise(J, _CFG))
    np.testing.assert_allclose(sweep_arc(J, st, ss, batch_size=3, **kw), one, rtol=1e-12)
    np.testing.assert_allclose(sweep_arc(model, st, ss), one, rtol=1e-12)
    assert sweep_arc(J, st[:0], ss[:0], **kw).shape == (0, 3)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["whitened", "sqrt", "gram"])
@pytest.mark.parametrize("shape_model", ["limb", "radius"])
def test_gradient_equals_central_differences(J, shape_model, method):
    model = arc_sensitivity(J, dataclasses.replace(_CFG, shape_model=shape_model), method=method)

    @eqx.filter_jit
    def f(model, v):
        return model(jnp.exp(v[0]), jnp.exp(v[1]))

    x = np.array([0.0, math.log(0.1)])
    g = np.asarray(eqx.filter_jit(lambda m, v: jax.jacfwd(lambda u: f(m, u))(v))(model, x))
    h = 1e-4
    fd = np.stack([(np.asarray(f(model, x + h * e)) - np.asarray(f(model, x - h * e))) / (2 * h)
                   for e in np.eye(2)], axis=1)
    print(f"{shape_model}, {method}: d sigma_RTN / d(ln sigma_t, ln sigma_shape) [m] "
          f"{g.ravel() * 1e3}; "
          f"FD {fd.ravel() * 1e3}")
    assert np.all(np.isfinite(g)) and np.any(g != 0)
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max())


# -- errors ----------------------------------------------------------------------------------


@pytest.mark.slow
def test_constructor_errors(J):
    ps, noise = arc_parameters(J, _CFG), arc_noise(J, _CFG)
    for bad in (0, -6, 1.5, "6", True):
        with pytest.raises(ValueError, match="grid_stride must be a positive integer"):
            ArcSensitivity(J, ps, noise, grid_stride=bad)
    with pytest.raises(ValueError, match="method='cholesky': use 'whitened'"):
        ArcSensitivity(J, ps, noise, method="cholesky")
    with pytest.raises(ValueError, match="scenario 'occultations'"):
        ArcSensitivity(J, ps, noise, "occultations")
    with pytest.raises(ValueError, match="one noise sigma per row"):
        ArcSensitivity(J, ps, noise[:-1])
    radio = np.flatnonzero(J.mask & (J.kind != OCCULTATION))
    sig = noise.copy()
    sig[radio[3]] = 0.0
    with pytest.raises(ValueError, match="positive and finite for every unmasked radiometric"):
        ArcSensitivity(J, ps, sig)
    occ = np.flatnonzero(J.mask & (J.kind == OCCULTATION))
    dEdt = J.dEdt.copy()
    dEdt[occ[0]] = 0.0
    with pytest.raises(ValueError, match="grazing"):
        ArcSensitivity(dataclasses.replace(J, dEdt=dEdt), ps, noise)
    for kind in ("range", "doppler", "occultation"):
        bad = dict(range_km=0.015, doppler_km_s=1e-7, occultation_s=1.0)
        bad[[k for k in bad if k.startswith(kind)][0]] = -1.0
        with pytest.raises(ValueError, match=f"the {kind} noise sigma must be positive"):
            J.row_sigmas(**bad)


@pytest.mark.slow
def test_call_and_sweep_errors(J):
    model = arc_sensitivity(J, _CFG)
    kw = dict(parameters=arc_parameters(J, _CFG), sigma_obs=arc_noise(J, _CFG))
    with pytest.raises(Exception, match="occultation timing sigma must be positive"):
        jax.block_until_ready(_call(model, -1.0, 0.1))
    radius = arc_sensitivity(J, dataclasses.replace(_CFG, shape_model="radius"))
    with pytest.raises(Exception, match="radius\\) sigma must be positive"):
        jax.block_until_ready(_call(radius, 1.0, 0.0))
    with pytest.raises(ValueError, match="its method and grid_stride are fixed"):
        sweep_arc(model, [1.0], [0.1], grid_stride=6)
    with pytest.raises(ValueError, match="its parameters and noise sigmas are fixed"):
        sweep_arc(model, [1.0], [0.1], **kw)
    with pytest.raises(ValueError, match="needs parameters= .* and sigma_obs="):
        sweep_arc(J, [1.0], [0.1])
    with pytest.raises(ValueError, match="batch_size must be a positive integer"):
        sweep_arc(J, [1.0], [0.1], batch_size=0, **kw)
    with pytest.raises(ValueError, match="one value per configuration"):
        sweep_arc(J, [1.0, 2.0], [0.1], **kw)
    with pytest.raises(ValueError, match="every shape_sigma_km must be positive"):
        sweep_arc(J, [1.0], [-0.1], **kw)
