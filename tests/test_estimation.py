"""Estimation layer against closed forms, independent dense/augmented computations and
chi-square."""

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import optimistix as optx
import pytest
from scipy.stats import chi2

import lumiojax  # noqa: F401
from lumiojax import estimation as est
from lumiojax.frames import rtn_matrix
from lumiojax.propagation import flatten_names


def _problem(m=60, n=9, seed=0):
    rng = np.random.default_rng(seed)
    H = rng.normal(size=(m, n)) * rng.uniform(0.1, 10.0, n)  # badly scaled columns
    sig = rng.uniform(0.5, 2.0, m)
    ap = rng.uniform(0.2, 5.0, n)
    return H, sig, ap


SI, CI = np.arange(6), np.arange(6, 9)


# -- closed forms ---------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["qr", "normal"])
def test_linear_closed_form(method):
    H, sig, ap = _problem()
    c = est.batch_covariance(H, sig, np.ones(60), SI, CI, ap, method=method)
    W = np.diag(sig**-2.0)
    Hs, Hc = H[:, SI], H[:, CI]
    P = np.linalg.inv(Hs.T @ W @ Hs + np.diag(ap[SI] ** -2.0))
    S = -P @ Hs.T @ W @ Hc
    Pc = P + S @ np.diag(ap[CI] ** 2) @ S.T
    rel = lambda a, b: np.abs(np.asarray(a) - b).max() / np.abs(b).max()
    print(f"{method}: P rel {rel(c.covariance, P):.1e}, "
          f"Pc rel {rel(c.consider_covariance, Pc):.1e}")
    assert rel(c.covariance, P) < 1e-10
    assert rel(c.sensitivity, S) < 1e-10
    assert rel(c.consider_covariance, Pc) < 1e-10
    # Condition number of the scaled information matrix, independently with numpy.
    D = np.diag(ap[SI])
    Nt = D @ Hs.T @ W @ Hs @ D + np.eye(6)
    np.testing.assert_allclose(c.condition_number, np.linalg.cond(Nt), rtol=1e-8)


def test_consider_vs_augmented_state():
    """Consider covariance = covariance of the estimator that fixes c at c̄, computed from the
    augmented (x, c) linear model: x̂ − x = L [ν; δx0; δc] with L from the normal equations."""
    H, sig, ap = _problem(seed=1)
    c = est.batch_covariance(H, sig, np.ones(60), SI, CI, ap)
    Hs, Hc = H[:, SI], H[:, CI]
    W = np.diag(sig**-2.0)
    N = Hs.T @ W @ Hs + np.diag(ap[SI] ** -2.0)
    # estimator: x̂ = N⁻¹ (Hsᵀ W (z − Hc c̄) + P0⁻¹ x̄); error sources ν, x̄ − x, c − c̄ independent
    L_nu = np.linalg.solve(N, Hs.T @ W)
    L_x0 = np.linalg.solve(N, np.diag(ap[SI] ** -2.0))
    L_c = np.linalg.solve(N, Hs.T @ W @ Hc)
    Sig = np.diag(np.concatenate([sig**2, ap[SI] ** 2, ap[CI] ** 2]))
    L = np.hstack([L_nu, L_x0, L_c])
    Pc = L @ Sig @ L.T
    np.testing.assert_allclose(c.consider_covariance, Pc, rtol=1e-10, atol=1e-12 * np.abs(Pc).max())
    # Monte-Carlo-free check of the cross covariance sign: Cov(x̂ − x, c − c̄) = −S P_cc.
    np.testing.assert_allclose(L_c @ np.diag(ap[CI] ** 2), -c.sensitivity * ap[CI] ** 2, rtol=1e-10)
    np.testing.assert_allclose(
        est.consider_covariance(c.covariance, c.sensitivity, ap[CI] ** 2), Pc, rtol=1e-10
    )


def test_qr_vs_normal_and_jit_vmap_sweep():
    H, sig, ap = _problem(m=200, n=9, seed=2)
    def f(s, a):
        qr = est.batch_covariance(H, s, np.ones(200), SI, CI, a, condition=False)
        ne = est.batch_covariance(H, s, np.ones(200), SI, CI, a, method="normal", condition=False)
        return qr.consider_covariance, ne.consider_covariance

    scales = jnp.logspace(-2, 2, 7)
    qr, ne = jax.jit(jax.vmap(f))(scales[:, None] * sig, scales[::-1, None] * ap)
    rel = np.abs(qr - ne).max(axis=(1, 2)) / np.abs(qr).max(axis=(1, 2))
    print(f"QR vs normal, max rel over sweep: {rel.max():.1e}")
    assert rel.max() < 1e-10
    # The sweep element equals the direct computation.
    direct = est.batch_covariance(H, scales[3] * sig, np.ones(200), SI, CI, scales[3] * ap)
    np.testing.assert_allclose(qr[3], direct.consider_covariance, rtol=1e-12)


def test_gram_sweep_path_matches_rows():
    H, sig, ap = _problem(m=90, seed=3)
    group = np.repeat([0, 1, 2], 30)
    gs = np.array([0.7, 1.3, 2.1])
    G = est.gram_blocks(H, np.ones(90), group, 3)
    a = est.covariance_from_gram(G, gs, SI, CI, ap, condition=True)
    b = est.batch_covariance(H, gs[group], np.ones(90), SI, CI, ap)
    np.testing.assert_allclose(a.consider_covariance, b.consider_covariance, rtol=1e-10)
    np.testing.assert_allclose(a.condition_number, b.condition_number, rtol=1e-8)


def test_masks_padded_rows_change_nothing():
    H, sig, ap = _problem(m=40, seed=4)
    ref = est.batch_covariance(H, sig, np.ones(40), SI, CI, ap)
    Hp = np.vstack([H, np.full((10, 9), np.nan)])  # padding may hold anything
    sp = np.concatenate([sig, np.zeros(10)])  # even zero sigmas, as long as masked
    mk = np.concatenate([np.ones(40), np.zeros(10)])
    for method in ("qr", "normal"):
        pad = est.batch_covariance(Hp, sp, mk, SI, CI, ap, method=method)
        assert np.all(np.isfinite(pad.consider_covariance))
        np.testing.assert_allclose(pad.consider_covariance, ref.consider_covariance, rtol=1e-11)
    # Masking a real row equals deleting it.
    mk2 = np.r_[np.ones(5), 0.0, np.ones(34)]
    a = est.batch_covariance(H, sig, mk2, SI, CI, ap)
    keep = np.arange(40) != 5
    b = est.batch_covariance(H[keep], sig[keep], np.ones(39), SI, CI, ap)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-11)


def test_batch_least_squares_linear():
    H, sig, ap = _problem(seed=5)
    rng = np.random.default_rng(9)
    r = rng.normal(size=60)
    dbar = rng.normal(size=6)
    e = est.batch_least_squares(H, r, sig, np.ones(60), SI, CI, ap, dbar)
    W = np.diag(sig**-2.0)
    Hs = H[:, SI]
    P0i = np.diag(ap[SI] ** -2.0)
    x = np.linalg.solve(Hs.T @ W @ Hs + P0i, Hs.T @ W @ r + P0i @ dbar)
    np.testing.assert_allclose(e.value, x, rtol=1e-10, atol=1e-12)
    assert e.result == optx.RESULTS.successful
    c = est.batch_covariance(H, sig, np.ones(60), SI, CI, ap)
    np.testing.assert_allclose(e.covariance, c.covariance, rtol=1e-14)


# -- limb model --------------------------------------------------------------------------------


def test_limb_timing_sigma():
    s = est.limb_timing_sigma(
        np.array([1.0, 1.0, 0.015]), np.array([-0.2, 0.5, 0.0]), 0.1, np.array([1, 1, 0])
    )
    np.testing.assert_allclose(s, [np.hypot(1.0, 0.5), np.hypot(1.0, 0.2), 0.015], rtol=1e-14)
    with pytest.raises(Exception, match="grazing"):
        est.limb_timing_sigma(np.ones(2), np.array([0.0, 1.0]), 0.1, np.array([1, 1]))


# -- multi-arc ---------------------------------------------------------------------------------


@pytest.mark.parametrize("n_gs", [0, 2])
def test_multi_arc_vs_dense(n_gs):
    rng = np.random.default_rng(10 + n_gs)
    A, m, nl, ng = 3, 30, 5, 6  # local: 4 solve + 1 consider; global: n_gs solve, rest consider
    Hl = rng.normal(size=(A, m, nl))
    Hg = rng.normal(size=(A, m, ng))
    Hg[1, :, 4] = 0.0  # a "star" not seen in arc 1
    sig = rng.uniform(0.5, 2.0, (A, m))
    mask = np.ones((A, m))
    mask[2, -7:] = 0.0
    Hl[2, -7:] = np.nan  # padded rows
    dl = rng.uniform(0.5, 3.0, (A, nl))
    dg = rng.uniform(0.5, 3.0, ng)
    ls, lc = np.arange(4), np.array([4])
    gs, gc = np.arange(n_gs), np.arange(n_gs, ng)
    res = est.multi_arc_covariance(Hl, Hg, sig, mask, ls, lc, gs, gc, dl, dg)
    # Dense: columns [arc0 local | arc1 local | arc2 local | global]
    Hd = np.zeros((A * m, A * nl + ng))
    for a in range(A):
        Hd[a * m:(a + 1) * m, a * nl:(a + 1) * nl] = np.nan_to_num(Hl[a])
        Hd[a * m:(a + 1) * m, A * nl:] = Hg[a]
    solve = np.concatenate([a * nl + ls for a in range(A)] + [A * nl + gs])
    cons = np.concatenate([a * nl + lc for a in range(A)] + [A * nl + gc])
    apr = np.concatenate([dl.ravel(), dg])
    d = est.batch_covariance(Hd, sig.ravel(), mask.ravel(), solve, cons, apr)
    nls = ls.size
    for consider in (False, True):
        P = np.asarray(d.consider_covariance if consider else d.covariance)
        loc = res.local_consider_covariance if consider else res.local_covariance
        for a in range(A):
            blk = P[a * nls:(a + 1) * nls, a * nls:(a + 1) * nls]
            np.testing.assert_allclose(loc[a], blk, rtol=1e-9, atol=1e-12)
        for a, b in ((0, 1), (2, 0), (1, 1)):  # arc blocks, off-diagonal ones included
            np.testing.assert_allclose(
                res.block(a, b, consider), P[a * nls:(a + 1) * nls, b * nls:(b + 1) * nls],
                rtol=1e-9, atol=1e-12,
            )
        if n_gs:
            g0 = A * nls
            gg = res.global_consider_covariance if consider else res.global_covariance
            np.testing.assert_allclose(gg, P[g0:, g0:], rtol=1e-9, atol=1e-12)
            cr = res.cross_consider_covariance if consider else res.cross_covariance
            for a in range(A):
                np.testing.assert_allclose(cr[a], P[a * nls:(a + 1) * nls, g0:], rtol=1e-9,
                                           atol=1e-12)
                J = res.joint(a, consider)
                idx = np.r_[a * nls:(a + 1) * nls, g0:P.shape[0]]
                np.testing.assert_allclose(J, P[np.ix_(idx, idx)], rtol=1e-9, atol=1e-12)
    # Arcs are correlated through the shared global consider parameters.
    assert np.abs(np.asarray(res.block(0, 1, True))).max() > 1e-6


# -- mapping -------------------------------------------------------------------------------------


def test_mapping_vs_hand_computation():
    rng = np.random.default_rng(20)
    g, ns, nc = 5, 4, 2
    phi_s = rng.normal(size=(g, 6, ns))
    phi_c = rng.normal(size=(g, 6, nc))
    X = rng.normal(size=(ns, ns))
    P = X @ X.T + np.eye(ns)
    S = rng.normal(size=(ns, nc))
    sc = np.array([0.3, 2.0])
    r = rng.normal(size=(g, 3)) * 4e5
    v = rng.normal(size=(g, 3))
    Pc = P + S @ np.diag(sc**2) @ S.T
    out = est.rtn_covariance(est.map_covariance(phi_s, Pc, phi_c, S, sc), r, v)
    for k in range(g):
        # Independent: joint covariance of (x̂ − x, c − c̄), then the linear map [Φs, −Φc].
        C = np.block([[Pc, -S @ np.diag(sc**2)], [-np.diag(sc**2) @ S.T, np.diag(sc**2)]])
        J = np.hstack([phi_s[k], -phi_c[k]])
        Pk = J @ C @ J.T
        Rh = r[k] / np.linalg.norm(r[k])
        Nh = np.cross(r[k], v[k])
        Nh /= np.linalg.norm(Nh)
        M = np.stack([Rh, np.cross(Nh, Rh), Nh])
        T = np.kron(np.eye(2), M)
        np.testing.assert_allclose(out[k], T @ Pk @ T.T, rtol=1e-10, atol=1e-12)
    sig = est.rtn_sigma(out)
    np.testing.assert_allclose(sig, np.sqrt(np.diagonal(out, axis1=1, axis2=2)), rtol=1e-14)
    ts = np.array([0.0, 1.0, 2.0, 4.0, 8.0])
    avg = est.arc_average(sig, ts)
    np.testing.assert_allclose(avg, np.trapezoid(np.asarray(sig), ts, axis=0) / 8.0, rtol=1e-13)
    # The same inside a program (traced: the jnp path) as on the host (numpy).
    traced = jax.jit(est.arc_average)(jnp.asarray(sig), jnp.asarray(ts))
    np.testing.assert_allclose(traced, avg, rtol=1e-14)
    for bad in (ts[::-1], ts[:1]):
        with pytest.raises(ValueError, match="at least two strictly increasing epochs"):
            est.arc_average(np.asarray(sig)[:bad.size], bad)


def _toy_arc():
    """A linear toy 'arc': states x(t) = Φ(t) p with named columns, rows = radiometric + occ."""
    rng = np.random.default_rng(30)
    tree = {"y0": np.zeros(6), "srp_scale": 0.0, "stochastic": np.zeros((2, 3)),
            "gm": {"moon": 0.0, "sun": 0.0}}
    pnames = flatten_names({"y0": tree["y0"]}) + flatten_names(
        {k: tree[k] for k in ("gm", "srp_scale", "stochastic")})
    names = pnames + ["moon_radius", "star.1.ra", "star.1.dec", "station.A[0]", "station.A[1]",
                      "station.A[2]", "trop_wet.A", "trop_dry.A", "iono_day.A", "iono_night.A",
                      "eop.xp", "eop.yp", "eop.ut1"]
    g = 12
    ts = np.arange(g) * 600.0
    phi = rng.normal(size=(g, 6, len(pnames)))
    m = 40
    H = rng.normal(size=(m, len(names)))
    occ = np.zeros(m, bool)
    occ[30:] = True
    sig = np.where(occ, 1.0, 0.01)
    dEdt = rng.uniform(0.1, 0.5, m)
    ref = np.hstack([rng.normal(size=(g, 3)) * 4e5, rng.normal(size=(g, 3))])
    return H, names, phi, pnames, ts, ref, sig, occ, dEdt


def test_covariance_analysis_end_to_end():
    H, names, phi, pnames, ts, ref, sig, occ, dEdt = _toy_arc()
    ps = est.lumio_table3(2, [1], ["A"], shape_model="limb")
    scen = {"radiometric": ~occ, "radiometric+occultations": np.ones_like(occ)}
    res = est.covariance_analysis(H, names, ps, sig, scen, phi, pnames, ts, ref, dEdt=dEdt,
                                  occultation=occ)
    assert res.scenarios == tuple(scen)
    assert res.names[:6] == tuple(f"y0[{i}]" for i in range(6))
    assert "gm.moon" in res.consider_names and "gm.sun" not in res.consider_names
    assert "moon_radius" not in res.names  # limb model: radius ignored
    # Independent recomputation of scenario 1 at one epoch.
    sel = ps.select(names)
    si, ci = sel.solve_idx, sel.consider_idx
    s_eff = np.where(occ, np.sqrt(sig**2 + (0.1 / dEdt) ** 2), sig)
    W = np.diag(s_eff**-2.0)
    Hs, Hc = H[:, si], H[:, ci]
    P = np.linalg.inv(Hs.T @ W @ Hs + np.diag(sel.sigma[si] ** -2.0))
    S = -P @ Hs.T @ W @ Hc
    Pcc = np.diag(sel.sigma[ci] ** 2)
    pos = {n: j for j, n in enumerate(pnames)}
    col = lambda nm: np.stack(
        [phi[:, :, pos[n]] if n in pos else np.zeros((12, 6)) for n in nm], -1
    )
    k = 7
    Ps, Pc_ = col(sel.names_of(si))[k], col(sel.names_of(ci))[k]
    Jx = np.hstack([Ps, -Pc_])
    Cj = np.block([[P + S @ Pcc @ S.T, -S @ Pcc], [-Pcc @ S.T, Pcc]])
    Pk = Jx @ Cj @ Jx.T
    M = np.asarray(rtn_matrix(ref[k, :3], ref[k, 3:]))
    T = np.kron(np.eye(2), M)
    np.testing.assert_allclose(res.covariance_rtn[1, k], T @ Pk @ T.T, rtol=1e-9, atol=1e-15)
    # More data never hurts: the occultation scenario is no worse, per epoch and axis.
    assert np.all(res.sigma_rtn[1] <= res.sigma_rtn[0] * (1 + 1e-12))
    np.testing.assert_allclose(res.average, est.arc_average(res.sigma_rtn, ts), rtol=1e-14)
    assert np.all(res.formal_sigma_rtn <= res.sigma_rtn * (1 + 1e-12))
    # Radius model: moon_radius is solved for and no limb noise is added.
    res_r = est.covariance_analysis(H, names, est.lumio_table3(2, [1], ["A"], shape_model="radius"),
                                    sig, scen, phi, pnames, ts, ref)
    assert "moon_radius" in res_r.names
    with pytest.raises(ValueError, match="dEdt"):
        est.covariance_analysis(H, names, ps, sig, scen, phi, pnames, ts, ref, occultation=occ)
    # The budget's own host checks: its states must be the result's grid, and RTN-defined.
    from lumiojax.estimation.mapping import consider_budget

    with pytest.raises(ValueError, match=r"ref_states has shape \(11, 6\); expected \(12, 6\)"):
        consider_budget(res, ps, phi, pnames, ref[:-1])
    radial = ref.copy()
    radial[3, 3:] = radial[3, :3]  # velocity along the position: no orbit normal
    with pytest.raises(ValueError, match="RTN"):
        consider_budget(res, ps, phi, pnames, radial)


# -- parameter sets ----------------------------------------------------------------------------


def test_table3_and_reconfiguration():
    ps = est.lumio_table3(3, [141009, 7], ["CEBREROS", "KOUROU"])
    sig = dict(zip(ps.names, ps.sigma))
    role = dict(zip(ps.names, ps.roles))
    scope = dict(zip(ps.names, ps.scopes))
    assert sig["y0[0]"] == 100.0 and sig["y0[5]"] == 0.1 and sig["srp_scale"] == 1.0
    assert sig["stochastic[2,2]"] == 1e-12 and role["stochastic[0,1]"] == "solve"
    assert sig["gm.moon"] == 1.4e-4 and sig["gm.earth"] == 5e-4 and role["gm.earth"] == "consider"
    assert scope["gm.moon"] == "global" and scope["y0[3]"] == "local"
    assert sig["station.KOUROU[2]"] == pytest.approx(1e-4)
    assert sig["iono_night.CEBREROS"] == pytest.approx(6e-4)
    assert sig["trop_wet.KOUROU"] == pytest.approx(4e-5)
    assert sig["eop.ut1"] == 25e-5 and sig["eop.xp"] == 15e-9
    assert sig["star.141009.ra"] == pytest.approx(np.radians(1 / 3.6e6))
    assert role["gm.sun"] == "ignore" and role["moon_radius"] == "ignore"
    assert ps.limb_sigma == pytest.approx(0.1)
    pp = est.lumio_table3(3, [141009], [], star_sigma="paper", shape_model="radius")
    assert dict(zip(pp.names, pp.sigma))["star.141009.dec"] == pytest.approx(np.radians(8.54e-4))
    assert dict(zip(pp.names, pp.roles))["moon_radius"] == "solve" and pp.limb_sigma is None
    # Moving parameters between roles by glob; brackets are literal.
    q = ps.with_role(["gm.moon", "gm.earth"], "solve").with_role("stochastic[1,*", "consider")
    assert {"gm.moon", "gm.earth"} <= set(q.names_of(q.solve_idx))
    with pytest.raises(ValueError, match=r"'gm\.\w+' must be positive"):  # ignored, no sigma yet
        ps.with_role("gm.*", "solve")
    q2 = ps.with_sigma("gm.*", 1e-2).with_role("gm.*", "consider")
    assert "gm.sun" in q2.names_of(q2.consider_idx)
    assert set(q.names_of(q.index("consider"))) >= {"stochastic[1,0]", "stochastic[1,2]"}
    assert "stochastic[0,0]" in q.names_of(q.solve_idx)
    assert q.with_role("y0[0]", "ignore").roles[0] == "ignore"
    assert q.with_role("y0[0]", "ignore").roles[1] == "solve"
    # select aligns to Jacobian column order
    cols = ["gm.moon", "y0[1]", "y0[0]"]
    s = ps.select(cols)
    assert s.names == tuple(cols) and s.sigma.tolist() == [1.4e-4, 100.0, 100.0]
    # catalogue sigma propagation: sqrt(0.5² + (37·0.6)²) mas
    np.testing.assert_allclose(est.parameters.catalogue_star_sigma(0.5, 0.6, 37.0),
                               np.radians(np.hypot(0.5, 22.2) / 3.6e6), rtol=1e-14)


def test_error_paths():
    H, sig, ap = _problem(m=20)
    one = np.ones(20)
    with pytest.raises(Exception, match="noise sigma must be positive"):
        est.batch_covariance(H, np.r_[sig[:19], 0.0], one, SI, CI, ap)
    with pytest.raises(Exception, match="noise sigma must be positive"):  # under vmap too
        jax.vmap(lambda s: est.batch_covariance(H, s, one, SI, CI, ap).covariance)(
            jnp.stack([sig, -sig]))
    with pytest.raises(Exception, match="a priori sigma must be positive"):
        est.batch_covariance(H, sig, one, SI, CI, np.r_[ap[:8], 0.0])
    with pytest.raises(ValueError, match="sigma_obs has shape"):
        est.batch_covariance(H, sig[:5], one, SI, CI, ap)
    with pytest.raises(ValueError, match="apriori_sigma has shape"):
        est.batch_covariance(H, sig, one, SI, CI, ap[:4])
    with pytest.raises(ValueError, match="use jax.vmap"):
        est.batch_covariance(H[None], sig, one, SI, CI, ap)
    with pytest.raises(ValueError, match="both solve-for and consider"):
        est.batch_covariance(H, sig, one, SI, [0], ap)
    with pytest.raises(ValueError, match="outside"):
        est.batch_covariance(H, sig, one, SI, [42], ap)
    with pytest.raises(ValueError, match="method"):
        est.batch_covariance(H, sig, one, SI, CI, ap, method="svd")
    ps = est.lumio_table3(2)
    with pytest.raises(ValueError, match="unknown parameter pattern"):
        ps.with_role("gm.pluto", "solve")
    with pytest.raises(ValueError, match="role"):
        ps.with_role("gm.moon", "estimate")
    with pytest.raises(ValueError, match="not in the parameter set"):
        ps.select(["y0[0]", "gm.plutoo"])
    assert ps.select(["y0[0]", "gm.plutoo"], unknown="ignore").roles == ("solve", "ignore")
    with pytest.raises(ValueError, match="must be positive and finite"):
        est.Parameter("x", -1.0)
    with pytest.raises(ValueError, match="does not broadcast"):
        est.Parameter("x", [1.0, 2.0], shape=(3,))
    with pytest.raises(ValueError, match="star_sigma"):
        est.lumio_table3(2, star_sigma="ucac")
    with pytest.raises(ValueError, match="shape_model"):
        est.lumio_table3(2, shape_model="dem")
    with pytest.raises(ValueError, match="star_catalogue_sigmas has shape"):
        est.lumio_table3(2, [1, 2], star_catalogue_sigmas=np.ones((3, 2)))
    with pytest.raises(ValueError, match="duplicate"):
        est.ParameterSet.from_parameters([est.Parameter("a", 1.0), est.Parameter("a", 2.0)])


# -- Monte Carlo -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def mc():
    h, p_true, _ = est.montecarlo.kepler_range_problem()
    ap = np.array([1.0, 1.0, 1.0, 1e-3, 1e-3, 1e-3])
    return est.monte_carlo(h, p_true, 1e-3 * np.ones(36), ap, 64, jr.key(7)), h, p_true


@pytest.mark.slow
def test_monte_carlo_nees(mc):
    res, _, _ = mc
    n, N = 6, 64
    lo, hi = chi2.ppf([0.025, 0.975], n * N) / N
    assert (lo, hi) == pytest.approx(est.nees_interval(n, N), rel=1e-12)
    print(f"NEES mean {float(res.nees_mean):.3f} in [{lo:.3f}, {hi:.3f}] (n = {n}, {N} seeds)")
    assert bool(np.all(res.result == optx.RESULTS.successful))
    assert bool(np.all(np.asarray(res.steps) < 32))
    assert lo < float(res.nees_mean) < hi
    # Per-component normalised errors are ~N(0, 1): their sample variance lies in its interval.
    z = res.errors / np.sqrt(np.diagonal(res.covariance, axis1=1, axis2=2))
    v = np.asarray((z**2).mean(0))
    lo1, hi1 = chi2.ppf([0.001, 0.999], N) / N
    assert np.all((v > lo1) & (v < hi1)), v


@pytest.mark.slow
def test_estimate_converges_to_truth_without_noise(mc):
    _, h, p_true = mc
    ap = np.array([1.0, 1.0, 1.0, 1e-3, 1e-3, 1e-3])
    p_hat, P, H, sol = est.estimate(h, h(p_true), 1e-3 * np.ones(36), p_true + 0.5 * ap, ap)
    # With exact data the only pull away from the truth is the a priori: the linear estimate.
    A = H / 1e-3
    x = np.linalg.solve(A.T @ A + np.diag(ap**-2.0), np.diag(ap**-2.0) @ (0.5 * ap))
    np.testing.assert_allclose(p_hat - p_true, x, rtol=1e-3, atol=1e-9)
    np.testing.assert_allclose(P, np.linalg.inv(A.T @ A + np.diag(ap**-2.0)), rtol=1e-8)
