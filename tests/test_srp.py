"""Tests of lumiojax.forces.srp (flat-plate SRP, conical shadow) and lumiojax.attitude.

References are independent: the plate formula re-evaluated in numpy from literal constants, the
disc-overlap area by numerical quadrature (scipy), brute-force roll searches, central differences.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate

from lumiojax import attitude
from lumiojax.forces import srp

# Independent literals (not read from lumiojax.constants): TSI 1360.8 W/m^2, c, IAU AU.
TSI = 1360.8
C_MS = 299_792_458.0
AU_KM = 149_597_870.7
P_1AU = TSI / C_MS  # N/m^2
R_SUN_KM = 695_700.0
R_EARTH_KM = 6378.1363
R_MOON_KM = 1737.4

# A Sun-centred geometry with the Earth and Moon far out of the way (for unshadowed checks).
FAR = np.array([0.0, 0.0, 1e12])


def _plate_np(s, n, A, rs, rd, m, dist_km):
    """The flat-plate formula, in numpy, with km/s^2 output."""
    s = np.asarray(s, float) / np.linalg.norm(s)
    n = np.asarray(n, float) / np.linalg.norm(n)
    ct = float(n @ s)
    if ct <= 0.0:
        return np.zeros(3)
    P = P_1AU * (AU_KM / dist_km) ** 2
    return -P * A * ct / m * ((1 - rs) * s + 2 * (rs * ct + rd / 3) * n) * 1e-3


@pytest.fixture(scope="module")
def srp_jit():
    return jax.jit(srp.srp_acceleration)


@pytest.fixture(scope="module")
def shadow_jit():
    return jax.jit(srp.shadow_factor)


def _srp_through_attitude(r, r_moon, r_sun):
    R = attitude.body_to_icrf(r, r_moon, r_sun)
    return srp.srp_acceleration(r, r_sun, jnp.zeros(3), r_moon, R, srp.LUMIO_SPACECRAFT, 1.0, 0.0)


@pytest.fixture(scope="module")
def srp_att_jit():
    # SRP with the attitude law inside, and its Jacobian w.r.t. the spacecraft position.
    return jax.jit(_srp_through_attitude), jax.jit(jax.jacfwd(_srp_through_attitude))


@pytest.fixture(scope="module")
def one_plate():
    return srp.SpacecraftSurfaces([srp.FlatPlate(0.5, (0, 0, 1), 0.3, 0.2, False, "p")], 10.0)


# ------------------------------------------------------------------------------------------------
# Flat plate


@pytest.mark.parametrize("theta_deg", [0.0, 20.0, 45.0, 70.0, 89.0, 89.9999, 90.0, 91.0, 150.0])
def test_single_plate_matches_closed_form(srp_jit, one_plate, theta_deg):
    # Plate normal body +Z = ICRF +Z (R = I); the Sun at 1 AU at angle theta from the normal.
    th = np.radians(theta_deg)
    s_dir = np.array([np.sin(th), 0.0, np.cos(th)]) if theta_deg != 90.0 else np.eye(3)[0]
    r_sun = AU_KM * s_dir
    a = np.asarray(srp_jit(np.zeros(3), r_sun, FAR, -FAR, np.eye(3), one_plate, 1.0, 0.0))
    ref = _plate_np(s_dir, [0, 0, 1], 0.5, 0.3, 0.2, 10.0, AU_KM)
    if theta_deg >= 90.0:
        assert np.all(ref == 0.0)
        np.testing.assert_array_equal(a, 0.0)
    else:
        np.testing.assert_allclose(a, ref, rtol=1e-13, atol=1e-30)


def test_normal_incidence_and_distance_scaling(srp_jit, one_plate):
    # At normal incidence a = -P A/m (1 + rho_s + 2 rho_d/3) s, and P scales as 1/r^2.
    for d_au in (1.0, 2.0, 0.5):
        r_sun = np.array([0.0, 0.0, d_au * AU_KM])
        a = np.asarray(srp_jit(np.zeros(3), r_sun, FAR, -FAR, np.eye(3), one_plate, 1.0, 0.0))
        mag = P_1AU / d_au**2 * 0.5 / 10.0 * (1 + 0.3 + 2 * 0.2 / 3) * 1e-3
        np.testing.assert_allclose(a, [0.0, 0.0, -mag], rtol=1e-13, atol=1e-30)


def test_lumio_magnitude_hand_number(srp_jit):
    # Nominal attitude with the Sun exactly along body +Z (90 deg from the boresight): the lit
    # faces are bus +Z (0.06 m^2, rho_s 0, rho_d 0.25) and panel front (0.144 m^2, 0.115, 0.25),
    # both at normal incidence. Hand number: P/m [0.06 (1 + 0.5/3) + 0.144 (1.115 + 0.5/3)].
    hand = P_1AU / 28.7 * (0.06 * (1 + 0.5 / 3) + 0.144 * (1.115 + 0.5 / 3)) * 1e-3
    print(f"LUMIO SRP at 1 AU, Sun along +Z: hand {hand:.6e} km/s^2")
    r_sun = np.array([0.0, 0.0, AU_KM])
    a = srp_jit(np.zeros(3), r_sun, FAR, -FAR, np.eye(3), srp.LUMIO_SPACECRAFT, 1.0, 0.0)
    np.testing.assert_allclose(a, [0.0, 0.0, -hand], rtol=1e-13, atol=1e-30)
    assert 1e-11 < hand < 1e-10  # the ~1e-10 km/s^2 order of magnitude


def test_lumio_general_attitude_vs_numpy_plates(srp_jit):
    # An oblique Sun and a random rotation; the eight plates of Table 2 summed in numpy.
    rng = np.random.default_rng(1)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    r_sc = np.array([1.2e5, -3e5, 4e4])
    r_sun = np.array([0.7, -0.6, 0.2]) * 1.01 * AU_KM
    s = r_sun - r_sc
    plates = [
        ((1, 0, 0), 0.04, 0.0, 0.25), ((-1, 0, 0), 0.04, 0.0, 0.25),
        ((0, 1, 0), 0.06, 0.0, 0.25), ((0, -1, 0), 0.06, 0.0, 0.25),
        ((0, 0, 1), 0.06, 0.0, 0.25), ((0, 0, -1), 0.06, 0.0, 0.25),
        ((0, 0, 1), 0.144, 0.115, 0.25), ((0, 0, -1), 0.144, 0.115, 0.25),
    ]  # fmt: skip
    ref = sum(
        _plate_np(s, R @ np.array(n, float), A, rs, rd, 28.7, np.linalg.norm(s))
        for n, A, rs, rd in plates
    )
    a = np.asarray(srp_jit(r_sc, r_sun, FAR, -FAR, R, srp.LUMIO_SPACECRAFT, 1.0, 0.0))
    np.testing.assert_allclose(a, ref, rtol=1e-13, atol=1e-30)
    # Panel roll: at pi/2 the panel normals become body -+Y (Rx(pi/2) z = -y).
    ref_rolled = sum(
        _plate_np(s, R @ (np.array(n, float) if i < 6 else np.array([0.0, -n[2], 0.0])), A, rs, rd,
                  28.7, np.linalg.norm(s))
        for i, (n, A, rs, rd) in enumerate(plates)
    )  # fmt: skip
    a_rolled = np.asarray(srp_jit(r_sc, r_sun, FAR, -FAR, R, srp.LUMIO_SPACECRAFT, 1.0, np.pi / 2))
    np.testing.assert_allclose(a_rolled, ref_rolled, rtol=1e-12, atol=1e-30)


def test_scale_and_derivatives(srp_jit, srp_att_jit):
    r_sc = np.array([3.9e5, 5e4, 2e4])
    r_moon = np.array([3.8e5, 0.0, 0.0])
    r_sun = np.array([0.3, 0.9, 0.1]) * AU_KM
    r_e = np.zeros(3)
    R = attitude.body_to_icrf(r_sc, r_moon, r_sun)
    S = srp.LUMIO_SPACECRAFT
    a1 = srp_jit(r_sc, r_sun, r_e, r_moon, R, S, 1.0, 0.0)
    a2 = srp_jit(r_sc, r_sun, r_e, r_moon, R, S, 1.7, 0.0)
    np.testing.assert_allclose(a2, 1.7 * a1, rtol=1e-15)
    da_dk = jax.jit(jax.jacfwd(srp.srp_acceleration, argnums=6))(
        r_sc, r_sun, r_e, r_moon, R, S, 1.3, 0.0
    )
    np.testing.assert_allclose(da_dk, a1, rtol=1e-15)

    # Through the attitude law: a(r) with R = body_to_icrf(r, ...), jacfwd vs central
    # differences with a 1 km step (the field varies on ~1e5 km here).
    f, jac = srp_att_jit
    J = np.asarray(jac(r_sc, r_moon, r_sun))
    h = 1.0
    fd = np.stack(
        [(f(r_sc + h * e, r_moon, r_sun) - f(r_sc - h * e, r_moon, r_sun)) / (2 * h)
         for e in np.eye(3)], axis=1
    )  # fmt: skip
    err = np.max(np.abs(J - fd)) / np.max(np.abs(J))
    print(f"SRP jacobian vs central difference (1 km): rel err {err:.2e}")
    assert err < 1e-6
    assert np.all(np.isfinite(J))


def test_vmap_matches_loop(srp_jit):
    rng = np.random.default_rng(7)
    r_sc = rng.normal(size=(5, 3)) * 4e5
    r_moon = np.array([3.8e5, 1e4, 0.0])
    r_sun = np.array([0.3, 0.9, 0.1]) * AU_KM
    Rs = jax.vmap(attitude.body_to_icrf, in_axes=(0, None, None))(r_sc, r_moon, r_sun)
    av = jax.jit(jax.vmap(srp.srp_acceleration, in_axes=(0, None, None, None, 0)))(
        r_sc, r_sun, np.zeros(3), r_moon, Rs
    )
    for i in range(5):
        ai = srp_jit(r_sc[i], r_sun, np.zeros(3), r_moon, Rs[i], srp.LUMIO_SPACECRAFT, 1.0, 0.0)
        np.testing.assert_allclose(av[i], ai, rtol=1e-14, atol=1e-30)


def test_umbra_kills_srp(srp_jit):
    r_sun = np.array([AU_KM, 0.0, 0.0])
    r_sc = np.array([-4e5, 0.0, 0.0])  # behind the Earth (at origin), inside its umbra
    a = srp_jit(r_sc, r_sun, np.zeros(3), -FAR, np.eye(3), srp.LUMIO_SPACECRAFT, 1.0, 0.0)
    np.testing.assert_array_equal(a, 0.0)


# ------------------------------------------------------------------------------------------------
# Shadow


def _overlap_quad(a, b, c):
    """Area of the intersection of discs (0, 0; a) and (c, 0; b) by quadrature of chords."""
    lo, hi = max(-a, c - b), min(a, c + b)
    if hi <= lo:
        return 0.0

    def chord(x):
        ha = np.sqrt(max(a * a - x * x, 0.0))
        hb = np.sqrt(max(b * b - (x - c) ** 2, 0.0))
        return 2.0 * min(ha, hb)

    xm = (c * c + a * a - b * b) / (2 * c) if c > 0 else lo
    pts = [p for p in (xm,) if lo < p < hi]
    val, _ = integrate.quad(chord, lo, hi, points=pts or None, epsabs=0, epsrel=1e-13, limit=200)
    return val


def _nu_np(r_sc, r_sun, r_b, R_b):
    ds, db = r_sun - r_sc, r_b - r_sc
    a = np.arcsin(R_SUN_KM / np.linalg.norm(ds))
    b = np.arcsin(R_b / np.linalg.norm(db))
    c = np.arccos(ds @ db / np.linalg.norm(ds) / np.linalg.norm(db))
    return 1.0 - _overlap_quad(a, b, c) / (np.pi * a * a)


R_SUN_POS = np.array([AU_KM, 0.0, 0.0])
D_BEHIND = 4.0e5  # km behind the Earth on the anti-Sun side


def _path(y):
    return np.array([-D_BEHIND, y, 0.0])


def test_shadow_sunlit_umbra_penumbra(shadow_jit):
    assert float(shadow_jit(np.array([4e5, 1e4, 0.0]), R_SUN_POS, np.zeros(3), R_EARTH_KM)) == 1.0
    assert float(shadow_jit(np.array([0.0, 5e4, 0.0]), R_SUN_POS, np.zeros(3), R_EARTH_KM)) == 1.0
    assert float(shadow_jit(_path(0.0), R_SUN_POS, np.zeros(3), R_EARTH_KM)) == 0.0
    assert float(shadow_jit(_path(3000.0), R_SUN_POS, np.zeros(3), R_EARTH_KM)) == 0.0
    # Penumbra: between the inner (umbra) and outer cones, at 4e5 km ~ 4.55e3..8.3e3 km off axis.
    for y in (5000.0, 6500.0, 8000.0):
        nu = float(shadow_jit(_path(y), R_SUN_POS, np.zeros(3), R_EARTH_KM))
        assert 0.0 < nu < 1.0
        ref = _nu_np(_path(y), R_SUN_POS, np.zeros(3), R_EARTH_KM)
        assert abs(nu - ref) < 1e-9, (y, nu, ref)


def test_shadow_antumbra_moon(shadow_jit):
    # 1e6 km behind the Moon its disc is smaller than the Sun's: annular eclipse, nu = 1 - b^2/a^2.
    r_moon = np.array([3.8e5, 0.0, 0.0])
    r_sun = np.array([-AU_KM, 0.0, 0.0])
    r_sc = r_moon + np.array([1e6, 0.0, 0.0])
    a = np.arcsin(R_SUN_KM / np.linalg.norm(r_sun - r_sc))
    b = np.arcsin(R_MOON_KM / 1e6)
    nu = float(shadow_jit(r_sc, r_sun, r_moon, R_MOON_KM))
    np.testing.assert_allclose(nu, 1.0 - b * b / (a * a), rtol=1e-12)
    # Off-centre but still annular, and a partial phase: against quadrature.
    for dy in (300.0, 2000.0, 4000.0):
        r = r_sc + np.array([0.0, dy, 0.0])
        nu = float(shadow_jit(r, r_sun, r_moon, R_MOON_KM))
        assert abs(nu - _nu_np(r, r_sun, r_moon, R_MOON_KM)) < 1e-9


def test_shadow_continuous_and_finite_gradients_across_penumbra():
    ys = np.linspace(0.0, 12000.0, 24001)  # 0.5 km steps through umbra, penumbra, full Sun
    pts = np.stack([_path(y) for y in ys])
    nu_f = jax.jit(jax.vmap(srp.shadow_factor, in_axes=(0, None, None, None)))
    g_f = jax.jit(jax.vmap(jax.jacfwd(srp.shadow_factor), in_axes=(0, None, None, None)))
    nu = np.asarray(nu_f(pts, R_SUN_POS, np.zeros(3), R_EARTH_KM))
    g = np.asarray(g_f(pts, R_SUN_POS, np.zeros(3), R_EARTH_KM))
    assert nu[0] == 0.0 and nu[-1] == 1.0
    assert np.all(np.isfinite(nu)) and np.all(np.isfinite(g))
    assert np.all(np.diff(nu) >= -1e-15)  # monotone outwards along this path
    jump = np.max(np.abs(np.diff(nu)))
    # Steps must agree with the derivative (trapezoid rule): no hidden discontinuity anywhere.
    # Near a contact nu ~ eps^(3/2), so the two steps that straddle a contact carry an O(h^1.5)
    # trapezoid error (h / penumbra width ~ 1.4e-4 -> ~1e-6); all other steps are O(h^3).
    trap = np.abs(np.diff(nu) - 0.5 * (g[1:, 1] + g[:-1, 1]) * np.diff(ys))
    i0, i1 = np.argmax(nu > 1e-12), np.argmax(nu[::-1] < 1.0 - 1e-12)
    i1 = nu.size - i1  # first sample of full Sun (to rounding) after the outer contact
    contact = np.zeros(trap.size, bool)
    contact[i0 - 2 : i0 + 2] = contact[i1 - 3 : i1 + 1] = True
    print(
        f"penumbra path: max step {jump:.2e}, max |step - trapezoid(dnu/dy)| "
        f"{trap[~contact].max():.2e} (contact steps {trap[contact].max():.2e})"
    )
    assert jump < 3e-4
    assert trap[~contact].max() < 1e-7
    assert trap[contact].max() < 2e-6
    # And the values themselves along the path, against quadrature of the disc overlap.
    idx = np.arange(9000, 16600, 190)  # y = 4.5e3 .. 8.3e3 km, through the whole penumbra
    ref = np.array([_nu_np(pts[i], R_SUN_POS, np.zeros(3), R_EARTH_KM) for i in idx])
    err = np.max(np.abs(nu[idx] - ref))
    print(f"penumbra path vs quadrature ({idx.size} points): max |dnu| {err:.2e}")
    assert err < 1e-9
    # Full Sun: gradient exactly zero; umbra: zero to rounding (-2da/a + 2da/a) [1/km].
    assert np.all(g[i1 + 1 :] == 0.0)
    assert np.max(np.abs(g[: i0 - 1])) < 1e-18


def test_shadow_gradient_vs_central_difference_and_jacrev(shadow_jit):
    f = jax.jit(lambda r: srp.shadow_factor(r, R_SUN_POS, np.zeros(3), R_EARTH_KM))
    fwd, rev = jax.jit(jax.jacfwd(f)), jax.jit(jax.grad(f))
    for r in (_path(5200.0) + np.array([0.0, 0.0, 900.0]), _path(7700.0)):
        g = np.asarray(fwd(jnp.asarray(r)))
        np.testing.assert_allclose(rev(jnp.asarray(r)), g, rtol=1e-12, atol=1e-20)
        h = 0.1  # km
        fd = np.array([(f(r + h * e) - f(r - h * e)) / (2 * h) for e in np.eye(3)])
        err = np.max(np.abs(g - fd)) / np.max(np.abs(g))
        print(f"shadow gradient vs central difference (0.1 km): rel err {err:.2e}")
        assert err < 1e-6
    # Also w.r.t. the Sun and body positions and the body radius.
    gb = jax.jit(jax.jacfwd(srp.shadow_factor, argnums=(1, 2, 3)))(
        _path(6000.0), R_SUN_POS, np.zeros(3), R_EARTH_KM
    )
    assert all(np.all(np.isfinite(x)) for x in gb)
    hR = 0.01
    fR = shadow_jit
    fdR = (
        fR(_path(6000.0), R_SUN_POS, np.zeros(3), R_EARTH_KM + hR)
        - fR(_path(6000.0), R_SUN_POS, np.zeros(3), R_EARTH_KM - hR)
    ) / (2 * hR)
    np.testing.assert_allclose(gb[2], fdR, rtol=1e-6)


def test_shadow_gradient_finite_at_contacts():
    # Points within 1e-12 rad of first and second contact and exactly on the shadow axis.
    a = np.arcsin(R_SUN_KM / (AU_KM + D_BEHIND))
    b = np.arcsin(R_EARTH_KM / D_BEHIND)
    f = lambda r: srp.shadow_factor(r, R_SUN_POS, np.zeros(3), R_EARTH_KM)
    gf = jax.jit(jax.jacfwd(f))
    for c in (a + b - 1e-12, a + b + 1e-12, b - a - 1e-12, b - a + 1e-12, a + b, b - a):
        y = D_BEHIND * np.tan(c)  # separation ~ angle off the axis seen from the spacecraft
        g = np.asarray(gf(jnp.asarray(_path(y))))
        assert np.all(np.isfinite(g)) and np.all(np.abs(g) < 1e-2)
    g0 = np.asarray(gf(jnp.asarray(_path(0.0))))
    np.testing.assert_array_equal(g0, 0.0)


def test_shadow_and_srp_second_derivatives(srp_att_jit):
    # Second derivatives (for gradients of Jacobian-based quantities, e.g. a covariance with
    # respect to the initial state) are finite in full Sun, in the umbra and in penumbra, and
    # in penumbra equal central differences of the first derivative.
    f = lambda r: srp.shadow_factor(r, R_SUN_POS, np.zeros(3), R_EARTH_KM)
    gf, hf = jax.jit(jax.jacfwd(f)), jax.jit(jax.jacfwd(jax.jacfwd(f)))
    for y in (0.0, 3000.0, 20000.0):  # umbra (on the axis and off it), full Sun
        assert np.all(np.isfinite(np.asarray(hf(jnp.asarray(_path(y))))))
    np.testing.assert_array_equal(hf(jnp.asarray(_path(20000.0))), 0.0)
    for r in (_path(5200.0) + np.array([0.0, 0.0, 900.0]), _path(7700.0)):
        H = np.asarray(hf(jnp.asarray(r)))
        h = 0.1  # km
        fd = np.stack([(gf(r + h * e) - gf(r - h * e)) / (2 * h) for e in np.eye(3)], axis=1)
        err = np.max(np.abs(H - fd)) / np.max(np.abs(H))
        print(f"shadow Hessian vs central difference of its gradient: rel err {err:.2e}")
        assert err < 1e-6
    # The whole SRP acceleration with the attitude law, sunlit: d2a/dr2 finite and equal to
    # central differences of the Jacobian.
    _, jac = srp_att_jit
    hess = jax.jit(jax.jacfwd(jax.jacfwd(_srp_through_attitude)))
    for r, r_moon, r_sun in GEOMS[:2]:
        H = np.asarray(hess(r, r_moon, r_sun))
        assert np.all(np.isfinite(H))
        h = 1.0  # km
        fd = np.stack([(jac(r + h * e, r_moon, r_sun) - jac(r - h * e, r_moon, r_sun)) / (2 * h)
                       for e in np.eye(3)], axis=2)
        err = np.max(np.abs(H - fd)) / np.max(np.abs(H))
        print(f"SRP Hessian vs central difference of its Jacobian: rel err {err:.2e}")
        assert err < 1e-5


# ------------------------------------------------------------------------------------------------
# Attitude


GEOMS = [
    (np.array([4.4e5, 3e4, -2e4]), np.array([3.8e5, 1e4, 0.0]), np.array([1e8, -1.1e8, 2e7])),
    (np.array([-1e5, 4e5, 1e5]), np.array([0.0, 3.8e5, 3e4]), np.array([-1.4e8, 3e7, 1e7])),
    (np.array([1e3, 2e3, 4e5]), np.array([0.0, 0.0, 3.8e5]), np.array([0.2e8, 0.1e8, 1.4e8])),
]


@pytest.mark.parametrize("geom", range(len(GEOMS)))
def test_attitude_frame(geom):
    r_sc, r_moon, r_sun = GEOMS[geom]
    R = np.asarray(jax.jit(attitude.body_to_icrf)(r_sc, r_moon, r_sun))
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)
    bore = (r_moon - r_sc) / np.linalg.norm(r_moon - r_sc)
    np.testing.assert_allclose(R[:, 0], bore, atol=1e-15)
    s = (r_sun - r_sc) / np.linalg.norm(r_sun - r_sc)
    assert abs(R[:, 1] @ s) < 1e-15  # body Y normal to the Sun-spacecraft-Moon plane
    # Brute force: roll a normal perpendicular to the boresight through 2*pi and keep the best.
    e1 = np.cross(bore, [0.3, -0.5, 0.8])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(bore, e1)
    phi = np.linspace(0.0, 2 * np.pi, 200_001)
    normals = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
    inc = normals @ s
    best = normals[np.argmax(inc)]
    n = np.asarray(attitude.panel_normal(r_sc, r_moon, r_sun))
    assert n @ s >= inc.max() - 1e-15
    assert n @ s <= inc.max() + 1e-9  # grid step 3e-5 rad: incidence error <= (3e-5)^2/2
    assert np.arccos(min(1.0, float(n @ best))) < 4e-5
    np.testing.assert_allclose(n, R[:, 2], atol=0)


@pytest.fixture(scope="module")
def att_jac():
    return jax.jit(jax.jacfwd(attitude.body_to_icrf, argnums=(0, 1, 2)))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_attitude_degenerate_sun_on_boresight(sign, att_jac, srp_att_jit):
    r_sc = np.array([4.4e5, 3e4, -2e4])
    r_moon = np.array([3.8e5, 1e4, 0.0])
    r_sun = r_sc + sign * 1e8 * (r_moon - r_sc) / np.linalg.norm(r_moon - r_sc)
    R = np.asarray(attitude.body_to_icrf(r_sc, r_moon, r_sun))
    assert np.all(np.isfinite(R))
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)
    assert all(np.all(np.isfinite(j)) for j in att_jac(r_sc, r_moon, r_sun))
    # SRP through the degenerate attitude stays finite too.
    assert np.all(np.isfinite(srp_att_jit[1](r_sc, r_moon, r_sun)))


def test_attitude_vmap():
    r_sc = np.stack([g[0] for g in GEOMS])
    r_moon = np.stack([g[1] for g in GEOMS])
    r_sun = np.stack([g[2] for g in GEOMS])
    Rv = jax.jit(jax.vmap(attitude.body_to_icrf))(r_sc, r_moon, r_sun)
    for i in range(3):
        np.testing.assert_allclose(Rv[i], attitude.body_to_icrf(r_sc[i], r_moon[i], r_sun[i]),
                                   atol=1e-15)  # fmt: skip


# ------------------------------------------------------------------------------------------------
# Construction and error paths


def test_lumio_spacecraft_table2():
    S = srp.LUMIO_SPACECRAFT
    np.testing.assert_array_equal(S.area, [0.04, 0.04, 0.06, 0.06, 0.06, 0.06, 0.144, 0.144])
    np.testing.assert_array_equal(S.rho_s, [0, 0, 0, 0, 0, 0, 0.115, 0.115])
    np.testing.assert_array_equal(S.rho_d, [0.25] * 8)
    assert float(S.mass) == 28.7
    assert S.is_panel == (False,) * 6 + (True, True)
    assert float(srp.lumio_spacecraft(mass=25.0).mass) == 25.0
    # Normals are normalised at construction.
    p = srp.FlatPlate(1.0, (0, 3, 4), 0.1, 0.1)
    np.testing.assert_allclose(p.normal, (0, 0.6, 0.8), atol=1e-16)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(area=-0.1, normal=(0, 0, 1), rho_s=0.1, rho_d=0.1), "area must be finite and >= 0"),
        (dict(area=np.nan, normal=(0, 0, 1), rho_s=0.1, rho_d=0.1), "area must be finite"),
        (dict(area=0.1, normal=(0, 0, 0), rho_s=0.1, rho_d=0.1), "finite non-zero vector"),
        (dict(area=0.1, normal=(0, 1), rho_s=0.1, rho_d=0.1), r"normal must have shape \(3,\)"),
        (dict(area=0.1, normal=(0, 0, 1), rho_s=-0.1, rho_d=0.1), "reflectivities must be >= 0"),
        (dict(area=0.1, normal=(0, 0, 1), rho_s=0.1, rho_d=-0.2), "reflectivities must be >= 0"),
        (dict(area=0.1, normal=(0, 0, 1), rho_s=0.7, rho_d=0.4), r"rho_s \+ rho_d must be <= 1"),
    ],
)
def test_flat_plate_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        srp.FlatPlate(**kwargs, name="x")


def test_surfaces_errors():
    p = srp.FlatPlate(0.1, (0, 0, 1), 0.1, 0.1)
    with pytest.raises(ValueError, match="mass must be finite and > 0"):
        srp.SpacecraftSurfaces([p], 0.0)
    with pytest.raises(ValueError, match="mass must be finite and > 0"):
        srp.lumio_spacecraft(mass=-3.0)
    with pytest.raises(ValueError, match="non-empty sequence of FlatPlate"):
        srp.SpacecraftSurfaces([], 10.0)
    with pytest.raises(ValueError, match="non-empty sequence of FlatPlate"):
        srp.SpacecraftSurfaces([(0.1, (0, 0, 1), 0.1, 0.1)], 10.0)
    with pytest.raises(ValueError, match=r"rho_s \+ rho_d must be <= 1"):
        srp.lumio_spacecraft(panel_optical=(0.8, 0.25))


def test_shape_errors():
    z, R = np.zeros(3), np.eye(3)
    with pytest.raises(ValueError, match=r"r_sc must be a single vector of shape \(3,\).*vmap"):
        srp.srp_acceleration(np.zeros((2, 3)), z + 1e8, z, -FAR, R)
    with pytest.raises(ValueError, match=r"R_body_to_icrf must be one \(3, 3\)"):
        srp.srp_acceleration(z, z + 1e8, z, -FAR, np.eye(3)[None])
    with pytest.raises(ValueError, match=r"r_body must be a single vector"):
        srp.shadow_factor(z, z + 1e8, np.zeros(2), 1.0)
    with pytest.raises(ValueError, match=r"r_sun must be a single position.*vmap"):
        attitude.body_to_icrf(z, z + 1.0, np.zeros((4, 3)))
