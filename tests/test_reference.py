"""Ephemeris-model reference trajectory (lumiojax.trajectory.shooting / .reference, lumiojax.plots).

Independent references: each patch state re-propagated to the next with
`lumiojax.propagation.propagate` (not the shooting's own flow); the L2 point from the roots of
Szebehely's quintic (numpy) placed with DE421 Earth–Moon states read directly with jplephem; the
Sun phase angle recomputed with numpy from jplephem positions; DE421's Moon segment read with
jplephem for the SPK loader.

The fast tests run the machinery on 30 days (point masses + SRP, no pre-solve). The full-period
product (degree 20/20) is checked in the one `full_reference` test, which the default run (and CI)
deselects because generating 18 months takes far longer than CI allows on 2 cores:
``pytest -m full_reference tests/test_reference.py`` runs it.
"""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lumiojax  # noqa: F401  (float64)
from lumiojax.constants import DAY
from lumiojax.propagation import SolverOptions, propagate
from lumiojax.trajectory import reference as refmod
from lumiojax.trajectory.reference import (
    ReferenceTrajectory,
    cache_path,
    generate_reference,
    load_spk_trajectory,
    reference_trajectory,
)

SHORT = {
    "stop_utc": "2027-10-01T00:00:00",
    "degree_earth": 0,
    "degree_moon": 0,
    "presolve": False,
}
#: Continuity requirement at every patch.
MAX_DR_KM, MAX_DV_KMS = 1e-3, 1e-6
ESTRACK = Path(__file__).resolve().parents[2] / "shared" / "data" / "estrack" / "estrack_v04.bsp"


def _de421():
    import skyfield_data
    from jplephem.spk import SPK

    return SPK.open(str(Path(skyfield_data.__file__).parent / "data" / "de421.bsp"))


def _earth_moon_sun(ts):
    # Geocentric Moon state [km, km/s] and Sun position [km] with jplephem alone.
    k = _de421()
    jd = 2451545.0 + np.asarray(ts) / DAY
    pe, ve = k[3, 399].compute_and_differentiate(jd)
    pm, vm = k[3, 301].compute_and_differentiate(jd)
    sun = k[0, 10].compute(jd) - k[0, 3].compute(jd) - pe
    k.close()
    return (pm - pe).T, (vm - ve).T / DAY, sun.T


def _l2_distance(ts, states):
    # EML2 from the instantaneous geometry: γ = |L2 - Moon| / ℓ solves Szebehely's quintic
    # γ⁵ + (3-μ)γ⁴ + (3-2μ)γ³ - μγ² - 2μγ - μ = 0; L2 = r_M + γ ℓ x̂ (x̂ Earth→Moon).
    from lumiojax.constants import GM_EARTH, GM_MOON

    mu = GM_MOON / (GM_EARTH + GM_MOON)
    roots = np.roots([1.0, 3 - mu, 3 - 2 * mu, -mu, -2 * mu, -mu])
    gamma = float(roots[(np.abs(roots.imag) < 1e-12) & (roots.real > 0)].real[0])
    rm, _, _ = _earth_moon_sun(ts)
    ell = np.linalg.norm(rm, axis=1, keepdims=True)
    l2 = rm + gamma * rm  # r_M + γ ℓ (r_M/ℓ)
    return np.linalg.norm(states[:, :3] - l2, axis=1), gamma, ell


#: Segments of the packaged 18-month reference re-propagated by `test_packaged_reference`: a
#: deterministic subset (the first, the last and an even spread between them), not all of them
#: (each is a 20x20 propagation; the 30-day reference's are all checked, and the generation test
#: `test_full_period_reference` checks every one).
SAMPLED_SEGMENTS = 16


def _sampled_segments(n_segments: int, k: int = SAMPLED_SEGMENTS) -> np.ndarray:
    """Indices of `k` segments of `n_segments`: 0, n - 1 and evenly spaced between."""
    return np.unique(np.linspace(0, n_segments - 1, min(k, n_segments)).round().astype(int))


def _check_continuity(ref, dyn, segments=None):
    # Re-propagate each segment (every one, or the indices `segments`) from its patch state with
    # `propagate` (dense diffrax solve).
    cfg = ref.config
    step = jax.jit(
        lambda y, a, b: propagate(
            dyn, y, a, b, options=SolverOptions(rtol=cfg["rtol"], atol=cfg["atol"], max_steps=4096)
        )
        .state(b)
    )
    pe, ps = np.asarray(ref.patch_epochs), np.asarray(ref.patch_states)
    ks = np.arange(pe.size - 1) if segments is None else np.asarray(segments)
    assert ks.size and ks.min() >= 0 and ks.max() < pe.size - 1
    ends = np.array([np.asarray(step(ps[k], pe[k], pe[k + 1])) for k in ks])
    d = ends - ps[ks + 1]
    return np.linalg.norm(d[:, :3], axis=1).max(), np.linalg.norm(d[:, 3:], axis=1).max()


def _check_cycles(ref):
    # Each cycle: phase angle > 90° at the grid samples inside, < 90° just outside (numpy +
    # jplephem), numbered 1..n.
    assert [c.number for c in ref.cycles] == list(range(1, len(ref.cycles) + 1))
    ts, ys = np.asarray(ref.epochs), np.asarray(ref.states)
    edges = [e for c in ref.cycles for e, tr in ((c.start - 600.0, c.start == ts[0]),
                                                  (c.end + 600.0, c.end == ts[-1])) if not tr]
    t_all = np.concatenate([ts, edges])
    y_all = np.concatenate([ys, np.asarray(ref.states_at(jnp.asarray(edges)))]) if edges else ys
    rm, _, sun = _earth_moon_sun(t_all)
    s, d = sun - rm, y_all[:, :3] - rm
    cos = np.sum(s * d, 1) / np.linalg.norm(s, axis=1) / np.linalg.norm(d, axis=1)
    ang = np.degrees(np.arccos(cos))
    a_grid, a_edge = ang[: ts.size], ang[ts.size :]
    np.testing.assert_allclose(a_grid, np.degrees(np.asarray(ref.phase_angle)), atol=1e-9)
    for c in ref.cycles:
        inside = (ts > c.start + 600.0) & (ts < c.end - 600.0)
        assert np.all(a_grid[inside] > 90.0), f"cycle {c.number} dips below 90 deg inside"
        assert c.duration_days == pytest.approx((c.end - c.start) / DAY)
    assert np.all(a_edge < 90.0)
    # Outside all cycles the angle is below 90°.
    outside = np.ones(ts.size, bool)
    for c in ref.cycles:
        outside &= ~((ts >= c.start) & (ts <= c.end))
    assert np.all(a_grid[outside] <= 90.0)


@pytest.fixture(scope="module")
def short_ref():
    return generate_reference(SHORT, progress=False)


def test_short_continuity_and_l2(short_ref):
    ref = short_ref
    md = ref.metadata
    dr, dv = _check_continuity(ref, ref.dynamics())
    dist, gamma, _ = _l2_distance(np.asarray(ref.epochs), np.asarray(ref.states))
    print(
        f"\n30-d reference: {md['patches']} patches, {md['gauss_newton_steps']} GN steps; "
        f"re-propagated defects {dr * 1e3:.2e} m, {dv * 1e6:.2e} mm/s (need < 1 m, < 1 mm/s); "
        f"shooting's own {md['max_position_defect_km'] * 1e3:.2e} m; distance to L2 "
        f"{dist.min():.0f}-{dist.max():.0f} km (gamma {gamma:.6f}); timings {md['timings_s']}"
    )
    assert dr < MAX_DR_KM and dv < MAX_DV_KMS
    # The CR3BP member's Ax, Ay, Az are 18 000, 50 000, 41 000 km: a quasi-halo stays within
    # ~70 000 km of EML2 and never reaches it (its z excursion keeps it > 10 000 km away).
    assert 10_000.0 < dist.min() and dist.max() < 80_000.0


def test_short_state_interpolation(short_ref):
    ref = short_ref
    dyn = ref.dynamics()
    rng = np.random.default_rng(0)
    ts = np.sort(rng.uniform(ref.t0, ref.t1, 5))
    got = np.asarray(ref.states_at(jnp.asarray(ts)))
    want = np.array([ref.exact_state(t, dyn) for t in ts])
    dr = np.linalg.norm(got[:, :3] - want[:, :3], axis=1).max()
    dv = np.linalg.norm(got[:, 3:] - want[:, 3:], axis=1).max()
    print(f"\nHermite vs propagate: {dr * 1e3:.2e} m, {dv * 1e6:.2e} mm/s")
    assert dr < 1e-3 and dv < 1e-6
    # At the grid nodes the interpolant returns the stored states exactly.
    np.testing.assert_allclose(np.asarray(ref.state(ref.epochs[7])), np.asarray(ref.states[7]))


def test_short_cycles(short_ref):
    _check_cycles(short_ref)
    print(f"\n30-d cycles: {[(c.number, round(c.duration_days, 3)) for c in short_ref.cycles]}")
    assert len(short_ref.cycles) >= 1


def test_save_load_and_cache(short_ref, tmp_path, monkeypatch):
    ref = short_ref
    path = ref.save(tmp_path / "ref.npz")
    back = ReferenceTrajectory.load(path)
    for f in ("epochs", "states", "phase_angle", "patch_epochs", "patch_states"):
        np.testing.assert_array_equal(np.asarray(getattr(back, f)), np.asarray(getattr(ref, f)))
    assert back.cycles == ref.cycles and back.config == ref.config
    assert back.metadata["versions"]["lumiojax"] == lumiojax.__version__
    # A cached file for this configuration is loaded, not regenerated.
    calls = []

    def fake_generate(cfg, progress=True):
        calls.append(cfg)
        return ref

    monkeypatch.setattr(refmod, "generate_reference", fake_generate)
    ref.save(cache_path(SHORT, tmp_path))
    got = reference_trajectory(SHORT, cache_dir=tmp_path)
    assert calls == [] and got.cycles == ref.cycles
    # Any configuration change (even a cycle option) changes the key and regenerates.
    other = {**SHORT, "min_gap_days": 2.0}
    assert cache_path(other, tmp_path) != cache_path(SHORT, tmp_path)
    reference_trajectory(other, cache_dir=tmp_path, progress=False)
    assert len(calls) == 1 and calls[0]["min_gap_days"] == 2.0
    assert cache_path(other, tmp_path).exists()
    # refresh=True regenerates even when the file exists; $LUMIOJAX_CACHE sets the default dir.
    reference_trajectory(SHORT, cache_dir=tmp_path, refresh=True, progress=False)
    assert len(calls) == 2
    monkeypatch.setenv("LUMIOJAX_CACHE", str(tmp_path / "env"))
    assert cache_path(SHORT).parent == tmp_path / "env"


def test_plots(short_ref, tmp_path):
    from lumiojax.plots import plot_orbit_rotating, plot_phase_angle

    plot_orbit_rotating(short_ref, tmp_path / "orbit.png")
    plot_phase_angle(short_ref, tmp_path / "phase.png")
    for name in ("orbit.png", "phase.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_spk_loader_against_jplephem():
    import skyfield_data

    kpath = Path(skyfield_data.__file__).parent / "data" / "de421.bsp"
    t0 = 8.8e8
    ts, states = load_spk_trajectory(kpath, 301, t0, t0 + 2 * DAY, step=6 * 3600.0)
    rm, vm, _ = _earth_moon_sun(ts)
    assert ts.size == 9
    # The Moon's segment is centred on the EMB (3): the loader shifts it to the geocentre.
    np.testing.assert_allclose(states[:, :3], rm, atol=1e-6)
    np.testing.assert_allclose(states[:, 3:], vm, atol=1e-11)
    with pytest.raises(ValueError, match="has no segment for NAIF id -12345"):
        load_spk_trajectory(kpath, -12345, t0, t0 + DAY)
    with pytest.raises(ValueError, match="need t1 > t0"):
        load_spk_trajectory(kpath, 301, t0, t0 - DAY)
    with pytest.raises(FileNotFoundError, match="no SPK kernel"):
        load_spk_trajectory(kpath.with_name("nope.bsp"), 301, t0, t0 + DAY)
    with pytest.raises(ValueError, match="does not cover"):
        load_spk_trajectory(kpath, 301, 5e9, 5e9 + DAY)


def test_spk_loader_needs_spiceypy_for_other_types():
    pytest.importorskip("jplephem")
    if not ESTRACK.exists():
        pytest.skip(f"{ESTRACK} not present")
    try:
        import spiceypy  # noqa: F401

        pytest.skip("spiceypy is installed: the missing-dependency message cannot be shown")
    except ImportError:
        pass
    # The ESTRACK kernel holds type-8 segments, which jplephem cannot read.
    with pytest.raises(ImportError, match="install the optional dependency spiceypy"):
        load_spk_trajectory(ESTRACK, 398990, 8.8e8, 8.8e8 + DAY)


def test_error_paths(short_ref, tmp_path):
    with pytest.raises(ValueError, match="outside the ephemeris window"):
        generate_reference({"start_utc": "2026-01-01T00:00:00"}, progress=False)
    with pytest.raises(ValueError, match="outside the ephemeris window"):
        generate_reference({"stop_utc": "2029-12-01T00:00:00"}, progress=False)
    with pytest.raises(ValueError, match="must be after start_utc"):
        generate_reference({"stop_utc": "2027-08-20T00:00:00"}, progress=False)
    with pytest.raises(ValueError, match="unknown reference configuration keys"):
        cache_path({"segment_length": 2.0})
    with pytest.raises(ValueError, match="segment_days must be in"):
        cache_path({"segment_days": 10.0})
    with pytest.raises(ValueError, match="min_gap_days must be a finite number"):
        cache_path({"min_gap_days": -1.0})
    with pytest.raises(ValueError, match="family must be"):
        cache_path({"family": "east"})
    with pytest.raises(ValueError, match="presolve_tol must be in"):
        cache_path({"presolve_tol": 1e-6})
    with pytest.raises(ValueError, match="'srp' must be bool"):
        cache_path({"srp": "yes"})
    with pytest.raises(ValueError, match="outside the reference span"):
        short_ref.exact_state(short_ref.t1 + DAY)
    with pytest.raises(Exception, match="outside the reference trajectory's span"):
        short_ref.state(short_ref.t1 + DAY)
    with pytest.raises(ValueError, match="no science cycle 99"):
        short_ref.science_cycle(99)
    with pytest.raises(FileNotFoundError, match="no reference trajectory file"):
        ReferenceTrajectory.load(tmp_path / "missing.npz")
    np.savez(tmp_path / "bad.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not a reference trajectory file"):
        ReferenceTrajectory.load(tmp_path / "bad.npz")


def _check_full_period(ref, elapsed, segments=None):
    md = ref.metadata
    dr, dv = _check_continuity(ref, ref.dynamics(), segments)
    dist, _, _ = _l2_distance(np.asarray(ref.epochs), np.asarray(ref.states))
    durations = [round(c.duration_days, 2) for c in ref.cycles]
    print(
        f"\nfull reference ({elapsed:.0f} s incl. cache; generation {md['timings_s']}): "
        f"{md['patches']} patches, GN steps {md['gauss_newton_steps']}; re-propagated defects "
        f"({'all' if segments is None else len(segments)} segments) "
        f"{dr * 1e3:.2e} m, {dv * 1e6:.2e} mm/s; distance to L2 {dist.min():.0f}-{dist.max():.0f} "
        f"km; {len(ref.cycles)} science cycles (paper: about 22), durations {durations}, short "
        f"{[c.number for c in ref.cycles if c.short]}"
    )
    assert ref.config["degree_earth"] == 20 and ref.config["degree_moon"] == 20
    assert dr < MAX_DR_KM and dv < MAX_DV_KMS
    assert 10_000.0 < dist.min() and dist.max() < 80_000.0
    _check_cycles(ref)
    # ~one cycle per synodic month over 18 months, plus short pieces cut off by dips.
    assert 17 <= len(ref.cycles) <= 26


@pytest.mark.slow
def test_packaged_reference(tmp_path, monkeypatch):
    # The shipped default product: found without generating anything, for the default
    # configuration only, and still continuous in *today's* force model (`SAMPLED_SEGMENTS`
    # patches re-propagated: the first, the last and an even spread), a quasi-halo over the
    # whole period, with the science-cycle rule holding.
    import time

    def no_generate(cfg, progress=True):
        raise AssertionError("the packaged reference should have been used")

    monkeypatch.setattr(refmod, "generate_reference", no_generate)
    tic = time.perf_counter()
    ref = reference_trajectory(cache_dir=tmp_path, progress=False)
    elapsed = time.perf_counter() - tic
    assert elapsed < 5.0
    assert ref.config == json.loads(json.dumps(refmod._full_config(None), sort_keys=True))
    segments = _sampled_segments(np.asarray(ref.patch_epochs).size - 1)
    assert segments[0] == 0 and segments[-1] == np.asarray(ref.patch_epochs).size - 2
    _check_full_period(ref, elapsed, segments)
    # Any other configuration does not take it.
    with pytest.raises(AssertionError, match="packaged reference"):
        reference_trajectory({"min_gap_days": 1.0}, cache_dir=tmp_path, progress=False)


@pytest.mark.full_reference
def test_full_period_reference(tmp_path):
    import time

    tic = time.perf_counter()
    ref = reference_trajectory(cache_dir=tmp_path, refresh=True, progress=False)
    _check_full_period(ref, time.perf_counter() - tic)
