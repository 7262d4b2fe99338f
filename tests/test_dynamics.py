"""Dynamics and propagation against independent integrations and finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jplephem.spk import SPK
from scipy.integrate import solve_ivp

import lumiojax as lj
from lumiojax import constants
from lumiojax.dynamics import PLANETS, Dynamics
from lumiojax.ephemeris import default_kernel_path
from lumiojax.propagation import flatten_names, propagate, propagate_states, state_jacobian

DAY = constants.DAY
T0 = lj.time.tdb("2028-01-01T00:00:00")
T1 = T0 + 15 * DAY


@pytest.fixture(scope="module")
def y0_eml2(eph):
    # A state at the Earth–Moon L2 distance, co-rotating with the Moon: stays near EML2 for days.
    m = np.asarray(eph.state("moon", T0, "earth"))
    k = 1.0 + 61_350.0 / np.linalg.norm(m[:3])
    return jnp.asarray(np.concatenate([k * m[:3], k * m[3:]]))


@pytest.fixture(scope="module")
def pm_dyn(eph):
    return Dynamics(eph, relativity=False)


class _NumpyPointMass:
    """The same point-mass model written independently with jplephem + numpy."""

    def __init__(self):
        self.k = SPK.open(default_kernel_path())
        self.bodies = ("moon", "sun", *PLANETS)
        self.ids = {"sun": 10, "mercury": 1, "venus": 2, "mars": 4, "jupiter": 5, "saturn": 6,
                    "uranus": 7, "neptune": 8}

    def _ssb(self, naif, jd2):
        # Two-part Julian date keeps the epoch exact to float64 (a one-part JD rounds at 40 µs).
        k, jd = self.k, constants.JD_J2000
        if naif in (399, 301):
            return k[0, 3].compute(jd, jd2) + k[3, naif].compute(jd, jd2)
        return k[0, naif].compute(jd, jd2)

    def rhs(self, t, y):
        jd = t / DAY
        re = self._ssb(399, jd)
        r = y[:3]
        a = -constants.GM["earth"] * r / np.linalg.norm(r) ** 3
        for b in self.bodies:
            rb = self._ssb(301 if b == "moon" else self.ids[b], jd) - re
            d = rb - r
            a = a + constants.GM[b] * (d / np.linalg.norm(d) ** 3 - rb / np.linalg.norm(rb) ** 3)
        return np.concatenate([y[3:], a])


def test_point_mass_vs_scipy_dop853(pm_dyn, y0_eml2):
    ref = solve_ivp(_NumpyPointMass().rhs, (T0, T1), np.asarray(y0_eml2), method="DOP853",
                    rtol=1e-13, atol=1e-12, dense_output=True)
    assert ref.success
    traj = jax.jit(lambda y: propagate(pm_dyn, y, T0, T1))(y0_eml2)
    ts = np.linspace(T0, T1, 31)
    ours = np.asarray(traj.states(ts))
    theirs = ref.sol(ts).T
    err_km = np.max(np.linalg.norm(ours[:, :3] - theirs[:, :3], axis=1))
    print(f"max position difference vs scipy DOP853 over 15 d: {err_km * 1e3:.3e} m")
    assert err_km < 1e-3  # < 1 m
    # The states-only path (no dense output; what the Jacobians use) against the same reference.
    only = np.asarray(jax.jit(lambda y: propagate_states(pm_dyn, y, T0, ts))(y0_eml2))
    err_only = np.max(np.linalg.norm(only[:, :3] - theirs[:, :3], axis=1))
    print(f"propagate_states vs scipy DOP853: {err_only * 1e3:.3e} m")
    assert err_only < 1e-3


def test_relativity_and_force_terms_magnitudes(eph, y0_eml2):
    dyn = Dynamics.lumio(eph, t0=T0, t1=T1, degree_earth=20, degree_moon=20)
    acc = jax.jit(lambda t, y, p: dyn.accelerations(t, y, p))(T0, y0_eml2, dyn.default_params())
    mag = {k: float(jnp.linalg.norm(v)) for k, v in acc.items()}
    print({k: f"{v:.2e}" for k, v in mag.items()})
    # Independent orders of magnitude at EML2 (≈ 4.45e5 km from Earth, 6.1e4 km from the Moon):
    assert mag["earth"] == pytest.approx(
        constants.GM_EARTH / np.linalg.norm(y0_eml2[:3]) ** 2, rel=1e-12
    )
    # Earth 1PN: ~ (GM/r^2) * (v^2 + 4GM/r)/c^2 ~ 2e-6 * 1.1e-11 ~ 2e-17 km/s^2.
    assert 1e-18 < mag["1pn_earth"] < 1e-15
    # Moon's J2 at 6.1e4 km: 3 J2 GM R^2 / r^4 ~ 3*2e-4*4900*3.0e6/1.4e19 ~ 6e-13 km/s^2.
    assert 1e-14 < mag["moon_sh"] < 1e-11
    # SRP: ~ 4.5e-6 N/m^2 * 0.2 m^2 / 28.7 kg ~ 3e-8 m/s^2 = 3e-11 km/s^2.
    assert 5e-12 < mag["srp"] < 1e-10
    assert mag["stochastic"] == 0.0


def test_full_model_second_derivatives(eph, y0_eml2):
    # d2f/dy2 of the whole vector field (fields, 1PN, SRP with shadows and attitude, stochastic)
    # is finite and equals central differences of its Jacobian: Jacobians of Jacobian-based
    # results (a covariance against the initial state) are then finite too.
    dyn = Dynamics.lumio(eph, t0=T0, t1=T1, degree_earth=4, degree_moon=4)
    p = dyn.default_params()
    p["stochastic"] = p["stochastic"] + 1e-12
    t = T0 + 0.3 * DAY
    jac = jax.jit(jax.jacfwd(lambda y: dyn(t, y, p)))
    H = np.asarray(jax.jit(jax.jacfwd(jax.jacfwd(lambda y: dyn(t, y, p))))(y0_eml2))
    assert np.all(np.isfinite(H))
    for k, h in ((0, 1.0), (1, 1.0), (2, 1.0), (3, 1e-4)):
        e = np.zeros(6)
        e[k] = h
        fd = (np.asarray(jac(y0_eml2 + e)) - np.asarray(jac(y0_eml2 - e))) / (2 * h)
        err = np.max(np.abs(H[..., k] - fd)) / np.max(np.abs(H[..., k]))
        assert err < 1e-5, (k, err)


def test_jacobian_vs_central_differences(eph, y0_eml2):
    # A shorter arc keeps the test fast; columns: state, SRP scale, stochastic batches, GMs.
    t1 = T0 + 2 * DAY
    dyn = Dynamics.lumio(eph, t0=T0, t1=t1, degree_earth=0, degree_moon=8)
    p = dyn.default_params()
    p = {**p, "stochastic": jnp.full_like(p["stochastic"], 1e-12)}
    ts = jnp.array([T0 + 0.7 * DAY, t1])
    wrt = ["srp_scale", "stochastic", "gm"]
    states, jac, names = state_jacobian(dyn, y0_eml2, T0, t1, ts, p, wrt=wrt)
    assert jac.shape == (2, 6, len(names))
    assert names[:6] == [f"y0[{i}]" for i in range(6)]

    # The finite differences integrate at rtol = atol = 1e-14 and use 100 m / 0.1 mm/s steps: with
    # 1 m steps the rounding of |r| ~ 4e5 km (1e-10 km) and of the adaptive solve (~4e-9 km) alone
    # gives ~6e-6 relative noise, which would hide the 1e-6 requirement.
    prop = jax.jit(lambda y, q: propagate(dyn, y, T0, t1, q, options=lj.SolverOptions(
        rtol=1e-14, atol=1e-14)).states(ts))

    def fd(perturb, h):
        yp, qp = perturb(+h)
        ym, qm = perturb(-h)
        return (prop(yp, qp) - prop(ym, qm)) / (2 * h)

    cols = {}
    for i, h in enumerate([1e-1] * 3 + [1e-4] * 3):
        cols[f"y0[{i}]"] = (lambda i: lambda e: (y0_eml2.at[i].add(e), p))(i), h
    cols["srp_scale"] = (lambda e: (y0_eml2, {**p, "srp_scale": p["srp_scale"] + e})), 1e-2
    cols["stochastic[3,1]"] = (
        lambda e: (y0_eml2, {**p, "stochastic": p["stochastic"].at[3, 1].add(e)})
    ), 1e-10  # a 1e-10 km/s² step moves the state ~0.4 km: well above the solver noise
    for b in ("moon", "earth", "sun"):
        # relative steps 2e-4 (Moon), 2.5e-5 (Earth), 2.3e-4 (Sun: its tide is weak, so a
        # larger step)
        h = {"moon": 1.0, "earth": 10.0, "sun": 3e7}[b]
        cols[f"gm.{b}"] = (
            lambda b: lambda e: (y0_eml2, {**p, "gm": {**p["gm"], b: p["gm"][b] + e}})
        )(b), h
    for name, (perturb, h) in cols.items():
        j = names.index(name)
        ad = np.asarray(jac[..., j])
        num = np.asarray(fd(perturb, h))
        rel = np.max(np.abs(ad - num)) / np.max(np.abs(num))
        print(f"{name}: rel diff {rel:.2e}")
        assert rel < 1e-6, name


def test_flatten_names_order():
    tree = {"b": jnp.zeros((2, 2)), "a": jnp.zeros(()), "c": {"x": jnp.zeros(3)}}
    assert flatten_names(tree) == ["a", "b[0,0]", "b[0,1]", "b[1,0]", "b[1,1]", "c.x[0]",
                                   "c.x[1]", "c.x[2]"]


def test_errors(eph, y0_eml2):
    # A one-body model over one day keeps the few compiles of this test cheap.
    dyn = Dynamics(eph, third_bodies=("moon",), relativity=False)
    with pytest.raises(ValueError, match="must be after t0"):
        propagate(dyn, y0_eml2, T0 + DAY, T0)
    with pytest.raises(ValueError, match="one \\(6,\\) state"):
        propagate(dyn, jnp.zeros((2, 6)), T0, T0 + DAY)
    with pytest.raises(Exception, match="step budget"):
        jax.block_until_ready(propagate(dyn, y0_eml2, T0, T0 + DAY,
                                        options=lj.SolverOptions(max_steps=3)).solution.ys)
    with pytest.raises(Exception, match="not finite"):
        jax.block_until_ready(propagate(dyn, y0_eml2.at[0].set(jnp.nan), T0, T0 + DAY).solution.ys)
    traj = propagate(dyn, y0_eml2, T0, T0 + DAY)
    with pytest.raises(Exception, match="outside the propagated arc"):
        jax.block_until_ready(traj.state(T0 + 2 * DAY))
    with pytest.raises(ValueError, match="unknown third bodies"):
        Dynamics(eph, third_bodies=("moon", "vulcan"))
    with pytest.raises(ValueError, match="needs an EarthOrientation"):
        Dynamics(eph, earth_field=lj.GravityField.earth(degree=4))
    with pytest.raises(ValueError, match="strictly increasing"):
        Dynamics(eph, stochastic_edges=[T0, T0])
    with pytest.raises(Exception, match="reaches outside the ephemeris"):
        jax.block_until_ready(
            propagate(dyn, y0_eml2, eph.t_stop - DAY, eph.t_stop + DAY).solution.ys
        )
    with pytest.raises(ValueError, match="non-decreasing"):
        propagate_states(dyn, y0_eml2, T0, jnp.array([T0 + DAY, T0 + 0.5 * DAY]))
    with pytest.raises(ValueError, match="before t0"):
        propagate_states(dyn, y0_eml2, T0, jnp.array([T0 - 1.0, T0 + DAY]))
    with pytest.raises(ValueError, match="non-empty 1-D"):
        propagate_states(dyn, y0_eml2, T0, jnp.zeros((0,)))
    with pytest.raises(ValueError, match="<= t1"):
        state_jacobian(dyn, y0_eml2, T0, T0 + DAY, jnp.array([T0 + 2 * DAY]), dyn.default_params(),
                       wrt=["gm"])
    with pytest.raises(ValueError, match="cannot differentiate"):
        state_jacobian(dyn, y0_eml2, T0, T0 + DAY, jnp.array([T0]), dyn.default_params(),
                       wrt=["srp"])


def test_padded_batches(eph, y0_eml2):
    # Padding to more batches (so arcs of different lengths share a compilation) keeps the real
    # batches and the arc's Jacobian: checked on an arc of exactly 9 batches, where the padding
    # would otherwise begin at t1 itself, against central differences of the padded model.
    from lumiojax.forces.stochastic import batch_edges

    t1 = T0 + 3 * DAY
    with pytest.raises(ValueError, match="n_batches=5 cannot cover the arc"):
        Dynamics.lumio(eph, t0=T0, t1=t1, degree_earth=0, degree_moon=0, n_batches=5)
    dyn = Dynamics.lumio(eph, t0=T0, t1=t1, degree_earth=0, degree_moon=0, n_batches=13)
    e = np.asarray(dyn.stochastic_edges)
    np.testing.assert_array_equal(e[:9], batch_edges(T0, t1)[:-1])
    assert e.size == 14 and e[9] == t1 + 1.0
    tq = jnp.asarray([t1 - 2 * 3600.0, t1 - 600.0, t1])
    base = dyn.default_params()

    def f(a):
        p = {**base, "stochastic": base["stochastic"].at[8, 0].set(a)}
        return propagate(dyn, y0_eml2, jnp.asarray(T0), jnp.asarray(t1), p).states(tq)[:, 0]

    ad = np.asarray(jax.jit(jax.jacfwd(f))(0.0))
    fj = jax.jit(f)
    fd = (np.asarray(fj(1e-9)) - np.asarray(fj(-1e-9))) / 2e-9
    print(f"padded batch partials vs central differences: {np.abs(ad / fd - 1).max():.1e}")
    np.testing.assert_allclose(ad, fd, rtol=1e-6)


def test_variational_equals_forward_mode_through_the_solve(eph, y0_eml2):
    # state_jacobian integrates variational equations; jax.jacfwd through the plain solve
    # (diffrax forward mode) differentiates the same discrete steps: the two agree to rounding.
    from jax.flatten_util import ravel_pytree

    dyn = Dynamics.lumio(eph, t0=T0, t1=T0 + 2 * DAY, degree_earth=4, degree_moon=4)
    p = dyn.default_params()
    ts = jnp.array([T0 + 0.3 * DAY, T0 + 2 * DAY])
    wrt = ["gm", "srp_scale", "stochastic"]
    states, jac, _ = state_jacobian(dyn, y0_eml2, T0, T0 + 2 * DAY, ts, p, wrt=wrt)
    free = (y0_eml2, {k: p[k] for k in wrt})
    flat, unravel = ravel_pytree(free)

    def f(x):
        y, sub = unravel(x)
        return propagate_states(dyn, y, T0, ts, {**p, **sub})

    ref = jax.jit(jax.jacfwd(f))(flat)
    rel = float(jnp.max(jnp.abs(jac - ref) / (jnp.max(jnp.abs(ref), axis=(0, 1)) + 1e-300)))
    print(f"variational vs jacfwd through the solve: max column-relative difference {rel:.2e}")
    assert rel < 1e-9
    np.testing.assert_allclose(np.asarray(states), np.asarray(jax.jit(f)(flat)), rtol=1e-12,
                               atol=1e-6)


@pytest.fixture(scope="module")
def linear_case(eph, y0_eml2):
    # A 2-day arc as a LinearTrajectory, and the same parameters for a plain propagation:
    # Earth, Moon and Sun point masses with 8-h stochastic batches (jump times, 6 + 3 + 18
    # columns); the full model's variational equations are checked in the test above.
    from jax.flatten_util import ravel_pytree

    from lumiojax.forces.stochastic import batch_edges

    dyn = Dynamics(eph, third_bodies=("moon", "sun"), relativity=False,
                   stochastic_edges=batch_edges(T0, T0 + 2 * DAY))
    p = dyn.default_params()
    wrt = ["gm", "stochastic"]
    traj, names = lj.propagation.linearised(dyn, y0_eml2, T0, T0 + 2 * DAY, p, wrt=wrt)
    flat, unravel = ravel_pytree((y0_eml2, {k: p[k] for k in wrt}))
    return dyn, p, traj, names, flat, unravel


def _epoch_of(traj):
    # An epoch that depends on the trajectory (like a light-time or root-finding epoch): the
    # mid-arc epoch shifted by 1 s per 1000 km of geocentric distance there.
    tm = T0 + 0.9 * DAY
    return tm + 1e-3 * jnp.linalg.norm(traj.position(tm))


def test_linearised_equals_state_jacobian(linear_case, y0_eml2):
    dyn, p, traj, names, flat, _ = linear_case
    ts = jnp.array([T0, T0 + 0.37 * DAY, T0 + 2 * DAY])
    states, jac, names_sj = state_jacobian(dyn, y0_eml2, T0, T0 + 2 * DAY, ts, p,
                                           wrt=["gm", "stochastic"])
    assert names == names_sj and traj.dp.shape == (len(names),)
    # At the solver's own epochs (t0, t1) the dense output is the solution; inside, the
    # interpolant of the same steps.
    np.testing.assert_allclose(np.asarray(traj.states(ts)), np.asarray(states), rtol=0,
                               atol=1e-7)
    lin = np.asarray(jax.vmap(traj.jacobian)(ts))
    scale = np.abs(np.asarray(jac)).max(axis=(0, 1)) + 1e-300
    err = np.max(np.abs(lin - np.asarray(jac)) / scale)
    d_state = np.abs(np.asarray(traj.states(ts) - states)).max()
    print(f"linearised vs state_jacobian: state {d_state:.1e} km, Jacobian column-relative "
          f"{err:.1e}")
    assert err < 1e-8


def test_jacobian_through_a_linear_trajectory_equals_the_solve(linear_case):
    # jax.jacfwd of a function of the state at a state-dependent epoch, (a) over dp of the
    # LinearTrajectory (its hand-written JVP), (b) through the propagation itself.
    import equinox as eqx

    dyn, p, traj, names, flat, unravel = linear_case

    def g(tr):
        t = _epoch_of(tr)
        x = tr.state(t)
        return jnp.concatenate([x, jnp.atleast_1d(jnp.dot(x[:3], x[3:]))])

    lin = np.asarray(jax.jit(jax.jacfwd(lambda dp: g(eqx.tree_at(lambda s: s.dp, traj, dp))))(
        traj.dp))

    def through(x):
        y, sub = unravel(x)
        return g(propagate(dyn, y, T0, T0 + 2 * DAY, {**p, **sub}))

    ref = np.asarray(jax.jit(jax.jacfwd(through))(flat))
    scale = np.abs(ref).max(axis=0) + 1e-300
    err = np.max(np.abs(lin - ref) / scale)
    print(f"jacfwd over dp vs through propagate: max column-relative difference {err:.1e}")
    assert err < 1e-8
    # The primal is the propagated one, to the integration error: the packed (y, Φ) solve and
    # the state-only solve interpolate between their own steps (measured 1.5 mm; rtol 1e-12).
    np.testing.assert_allclose(np.asarray(g(traj)), np.asarray(jax.jit(through)(flat)),
                               rtol=1e-9, atol=1e-5)


def test_linear_trajectory_derivatives_in_t_and_solution(linear_case, y0_eml2):
    # d state/dt is the interpolant's rate (central differences), also away from dp = 0, and
    # differentiating the LinearTrajectory with respect to the y0 it was built from gives the
    # state transition matrix (the JVP's solution-tangent branch).
    import equinox as eqx

    dyn, p, traj, names, flat, _ = linear_case
    dp = jnp.zeros(traj.dp.size).at[0].set(0.5).at[4].set(1e-5)
    tr = eqx.tree_at(lambda s: s.dp, traj, dp)
    t = T0 + 0.61 * DAY
    rate = np.asarray(jax.jacfwd(tr.state)(t))
    h = 5.0
    fd = (np.asarray(tr.state(t + h)) - np.asarray(tr.state(t - h))) / (2 * h)
    np.testing.assert_allclose(rate, fd, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(rate[:3], np.asarray(tr.state(t))[3:], rtol=1e-9)

    # (Point masses: this differentiates the variational equations, i.e. needs second
    # derivatives of the force model.)
    pm = Dynamics(dyn.ephemeris, third_bodies=("moon", "sun"), relativity=False)
    p_pm = pm.default_params()

    def built(y):
        return lj.propagation.linearised(pm, y, T0, T0 + 2 * DAY, p_pm, wrt=["gm"])[0].state(t)

    stm = np.asarray(jax.jit(jax.jacfwd(built))(y0_eml2))
    ref, _ = lj.propagation.linearised(pm, y0_eml2, T0, T0 + 2 * DAY, p_pm, wrt=["gm"])
    np.testing.assert_allclose(stm, np.asarray(ref.jacobian(t))[:, :6], rtol=1e-7,
                               atol=1e-9 * np.abs(stm).max())


def test_linear_trajectory_errors(linear_case):
    dyn, p, traj, *_ = linear_case
    with pytest.raises(ValueError, match="LinearTrajectory.state takes one epoch"):
        traj.state(jnp.array([T0, T0 + 1.0]))
    with pytest.raises(Exception, match="epoch outside the propagated arc"):
        jax.block_until_ready(traj.state(T0 + 3 * DAY))
    with pytest.raises(ValueError, match="cannot differentiate with respect to"):
        lj.propagation.linearised(dyn, traj.states(jnp.array([T0]))[0], T0, T0 + DAY, p,
                                  wrt=["nope"])
