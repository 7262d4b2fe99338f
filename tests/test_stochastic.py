"""Tests of lumiojax.forces.stochastic: batch edges and selection, rotation, Jacobians, errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lumiojax.forces import stochastic as st

T0 = 8.5e8  # ~2026-12 in TDB s past J2000
H8 = 8 * 3600.0
R_TEST = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()


@pytest.fixture(scope="module")
def batches():
    # 60 h = 7 full 8-h batches + one 4-h batch.
    return st.StochasticBatches.from_span(T0, T0 + 60 * 3600.0)


@pytest.fixture(scope="module")
def accel_jit(batches):
    return jax.jit(lambda t, a, R: st.stochastic_acceleration(t, batches.edges, a, R))


def test_batch_edges():
    e = st.batch_edges(T0, T0 + 86400.0)
    np.testing.assert_array_equal(e, T0 + np.array([0.0, H8, 2 * H8, 3 * H8]))
    e = st.batch_edges(T0, T0 + 90000.0)  # last batch 3600 s
    np.testing.assert_array_equal(e, T0 + np.array([0.0, H8, 2 * H8, 3 * H8, 90000.0]))
    e = st.batch_edges(T0, T0 + 1000.0)  # shorter than one batch
    np.testing.assert_array_equal(e, [T0, T0 + 1000.0])
    e = st.batch_edges(T0, T0 + 3 * H8 + 1e-7)  # rounding sliver merged into the last batch
    np.testing.assert_array_equal(e, T0 + np.array([0.0, H8, 2 * H8, 3 * H8 + 1e-7]))
    e = st.batch_edges(0.0, 10.0, length=4.0)
    np.testing.assert_array_equal(e, [0.0, 4.0, 8.0, 10.0])
    assert e.dtype == np.float64


def test_batches_properties(batches):
    assert batches.n_batches == 8
    np.testing.assert_array_equal(batches.edges, T0 + np.append(np.arange(8) * H8, 60 * 3600.0))
    np.testing.assert_array_equal(batches.jump_ts, T0 + np.arange(1, 8) * H8)
    assert batches.zeros().shape == (8, 3)
    assert batches.sigma == 1e-12


def test_right_batch_and_rotation(batches, accel_jit):
    rng = np.random.default_rng(3)
    acc = rng.normal(size=(8, 3)) * 1e-12
    e = batches.edges
    cases = []
    for k in range(8):
        cases += [(e[k] + 1.0, k), (0.5 * (e[k] + e[k + 1]), k), (e[k + 1] - 1.0, k), (e[k], k)]
    cases += [(e[0] - 1e5, 0), (e[-1], 7), (e[-1] + 1e5, 7)]  # clamped outside the arc
    for t, k in cases:
        a = np.asarray(accel_jit(t, acc, R_TEST))
        np.testing.assert_allclose(a, R_TEST @ acc[k], rtol=1e-14, atol=1e-30, err_msg=f"{t=}")
    # The method and the eager function agree with the jitted one.
    t = e[3] + 100.0
    np.testing.assert_allclose(batches.acceleration(t, acc, R_TEST), R_TEST @ acc[3], rtol=1e-14)


def test_vmap_over_time(batches, accel_jit):
    acc = np.arange(24.0).reshape(8, 3) * 1e-13
    ts = batches.edges[:-1] + 10.0
    Rs = np.stack([Rotation.from_rotvec([0.1 * k, 0.2, -0.3]).as_matrix() for k in range(8)])
    av = jax.jit(jax.vmap(lambda t, R: st.stochastic_acceleration(t, batches.edges, acc, R)))(
        ts, Rs
    )
    np.testing.assert_allclose(av, np.einsum("kij,kj->ki", Rs, acc), rtol=1e-14, atol=1e-30)


def test_jacobian_wrt_accels_is_rotation_block(batches):
    acc = np.zeros((8, 3))
    jac = jax.jit(jax.jacfwd(lambda t, a: st.stochastic_acceleration(t, batches.edges, a, R_TEST),
                             argnums=1))  # fmt: skip
    jrev = jax.jit(jax.jacrev(lambda t, a: st.stochastic_acceleration(t, batches.edges, a, R_TEST),
                              argnums=1))  # fmt: skip
    for k in (0, 4, 7):
        t = batches.edges[k] + 1234.0
        J = np.asarray(jac(t, acc))
        assert J.shape == (3, 8, 3)
        expected = np.zeros((3, 8, 3))
        expected[:, k, :] = R_TEST
        np.testing.assert_array_equal(J, expected)
        np.testing.assert_array_equal(jrev(t, acc), expected)
    # Derivative w.r.t. the epoch is zero inside a batch (piecewise constant).
    dt = jax.jacfwd(lambda t: st.stochastic_acceleration(t, batches.edges, np.ones((8, 3)), R_TEST))
    np.testing.assert_array_equal(dt(batches.edges[2] + 5.0), 0.0)


@pytest.mark.parametrize(
    "args, match",
    [
        ((T0, T0), "must be after its start"),
        ((T0, T0 - 1.0), "must be after its start"),
        ((T0, T0 + 10.0, 0.0), "batch length must be > 0"),
        ((T0, T0 + 10.0, -5.0), "batch length must be > 0"),
        ((T0, np.inf), "must be finite"),
    ],
)
def test_batch_edges_errors(args, match):
    with pytest.raises(ValueError, match=match):
        st.batch_edges(*args)


def test_batches_errors():
    with pytest.raises(ValueError, match="strictly increasing"):
        st.StochasticBatches([0.0, 10.0, 10.0])
    with pytest.raises(ValueError, match="strictly increasing"):
        st.StochasticBatches([0.0, 10.0, 5.0])
    with pytest.raises(ValueError, match=">= 2 epochs"):
        st.StochasticBatches([0.0])
    with pytest.raises(ValueError, match="1-D array"):
        st.StochasticBatches(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="must be finite"):
        st.StochasticBatches([0.0, np.nan])
    with pytest.raises(ValueError, match="sigma must be finite and > 0"):
        st.StochasticBatches([0.0, 1.0], sigma=0.0)
    with pytest.raises(ValueError, match="must be after its start"):
        st.StochasticBatches.from_span(T0, T0)


def test_acceleration_errors(batches):
    e = batches.edges
    with pytest.raises(ValueError, match=r"accels must have shape \(8, 3\)"):
        st.stochastic_acceleration(T0, e, np.zeros((7, 3)), R_TEST)
    with pytest.raises(ValueError, match=r"accels must have shape \(8, 3\)"):
        st.stochastic_acceleration(T0, e, np.zeros(24), R_TEST)
    with pytest.raises(ValueError, match=r"R_body_to_icrf must be one \(3, 3\)"):
        st.stochastic_acceleration(T0, e, np.zeros((8, 3)), np.eye(3)[None])
    with pytest.raises(ValueError, match="t must be a scalar epoch.*vmap"):
        st.stochastic_acceleration(np.array([T0, T0]), e, np.zeros((8, 3)), R_TEST)
    with pytest.raises(ValueError, match="1-D array of >= 2 epochs"):
        jax.jit(lambda ed: st.stochastic_acceleration(T0, ed, jnp.zeros((8, 3)), R_TEST))(e[None])


def test_traced_edges_equal_static(batches):
    # Edges passed through jit (so arcs share a compilation) pick the same batch as static ones,
    # at every edge and between them.
    e = batches.edges
    acc = jnp.asarray(np.arange(24.0).reshape(8, 3))
    f = jax.jit(jax.vmap(lambda t, ed: st.stochastic_acceleration(t, ed, acc, R_TEST),
                         in_axes=(0, None)))
    ts = np.concatenate([e, 0.5 * (e[1:] + e[:-1]), [e[0] - 10.0, e[-1] + 10.0]])
    want = np.stack([np.asarray(st.stochastic_acceleration(t, e, acc, R_TEST)) for t in ts])
    np.testing.assert_array_equal(np.asarray(f(jnp.asarray(ts), jnp.asarray(e))), want)
    with pytest.raises(ValueError, match="strictly increasing"):
        st.stochastic_acceleration(T0, e[::-1], np.zeros((8, 3)), R_TEST)
