"""Scale-out over devices: sweeps and Monte Carlo seeds sharded with jax.sharding.

The device count of a JAX process is fixed when JAX starts, so the two-device checks run in a
fresh interpreter with ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` (two CPU devices)
and compare against the unsharded computation in the same process.
"""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from lumiojax.parallel import sharded_map

_SCRIPT = textwrap.dedent(
    r"""
    import numpy as np
    import jax, jax.numpy as jnp, jax.random as jr
    import lumiojax as lj
    from lumiojax.parallel import sharded_map
    from lumiojax.estimation import montecarlo as mc
    from lumiojax.estimation.parameters import lumio_table3
    from lumiojax.estimation import OCCULTATION, Jacobians, sweep_arc

    assert len(jax.devices()) == 2, jax.devices()

    # 1. A vmapped function: sharded over both devices, padded (7 -> 8) and cut back.
    seen = []
    fj = jax.jit(jax.vmap(lambda a, b: jnp.sin(a) * b))
    def f(a, b):
        seen.append(a.sharding)  # the placed inputs, as sharded_map hands them over
        return fj(a, b)
    x, y = np.linspace(0.0, 1.0, 7), np.arange(7.0)
    out = sharded_map(f, x, y)
    assert out.shape == (7,)
    np.testing.assert_allclose(np.asarray(out), np.sin(x) * y, rtol=1e-15)
    assert len(seen[0].device_set) == 2 and tuple(seen[0].spec) == ("batch",), seen[0]

    # 2. Monte Carlo seeds: the same estimates on two devices as on one.
    h, p_true, _ = mc.kepler_range_problem()
    ap = np.array([1.0, 1.0, 1.0, 1e-3, 1e-3, 1e-3])
    a = mc.monte_carlo(h, p_true, 1e-3 * np.ones(36), ap, 9, jr.key(3), shard=True)
    b = mc.monte_carlo(h, p_true, 1e-3 * np.ones(36), ap, 9, jr.key(3), shard=False)
    np.testing.assert_allclose(np.asarray(a.errors), np.asarray(b.errors), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(a.nees), np.asarray(b.nees), rtol=1e-10)

    # 3. A covariance sweep on (synthetic) stored Jacobians: two devices = one device.
    rng = np.random.default_rng(0)
    stations = ("CEBREROS", "MALARGUE")
    ps = lumio_table3(3, [101, 202], list(stations))
    names = ps.names
    dyn = [n for n in names if n.startswith(("y0", "gm.earth", "gm.moon", "srp_scale",
                                             "stochastic"))]
    m_rad, m_occ, n_grid = 40, 12, 25
    kind = np.concatenate([np.zeros(m_rad // 2, int), np.ones(m_rad // 2, int),
                           np.full(m_occ, OCCULTATION)])
    H = rng.normal(size=(kind.size, len(names)))
    sig = np.where(kind == 0, 0.015, np.where(kind == 1, 1e-7, 1.0))
    ts = np.linspace(0.0, 86400.0, n_grid)
    r = np.array([4e5, 5e4, 1e4]); v = np.array([-0.1, 1.0, 0.05])
    states = np.tile(np.concatenate([r, v]), (n_grid, 1))
    phi = rng.normal(size=(n_grid, 6, len(dyn)))
    J = Jacobians(H, names, kind, np.ones(kind.size, bool),
                  np.where(kind == OCCULTATION, 0.5, 1.0), phi, dyn, ts, states)
    st, ss = np.geomspace(0.05, 20.0, 11), np.geomspace(0.005, 2.0, 11)
    s2 = sweep_arc(J, st, ss, parameters=ps, sigma_obs=sig, shard=True)
    s1 = sweep_arc(J, st, ss, parameters=ps, sigma_obs=sig, shard=False)
    assert s2.shape == (11, 3) and np.all(np.isfinite(s2))
    np.testing.assert_allclose(s2, s1, rtol=1e-10)
    print("OK", float(np.max(np.abs(s2 / s1 - 1))))
    """
)


@pytest.mark.slow
def test_two_cpu_devices():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               JAX_PLATFORMS="cpu")
    r = subprocess.run([sys.executable, "-c", _SCRIPT], env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "OK" in r.stdout
    print(r.stdout.strip().splitlines()[-1])


def test_one_device_is_plain_call():
    import jax
    import jax.numpy as jnp

    f = jax.jit(jax.vmap(lambda a: 2.0 * a))
    np.testing.assert_array_equal(np.asarray(sharded_map(f, np.arange(5.0))), 2.0 * np.arange(5.0))
    with pytest.raises(ValueError, match="same leading"):
        sharded_map(lambda a, b: a, jnp.zeros(3), jnp.zeros(4))
