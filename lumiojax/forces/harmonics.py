"""Spherical-harmonic gravity: acceleration and potential in the body-fixed frame.

The potential of a body with fully normalised Stokes coefficients $\\bar C_{nm}, \\bar S_{nm}$
(geodesy 4π normalisation, no Condon–Shortley phase) at body-fixed position $r$ is

$$U(r) = \\frac{GM}{r} \\sum_{n=0}^{N} \\left(\\frac{R}{r}\\right)^n \\sum_{m=0}^{n}
\\bar P_{nm}(\\sin\\varphi)\\,(\\bar C_{nm}\\cos m\\lambda + \\bar S_{nm}\\sin m\\lambda)
= \\frac{GM}{R}\\sum_{n,m} \\bar C_{nm}\\bar V_{nm} + \\bar S_{nm}\\bar W_{nm},$$

and the acceleration is $\\nabla U$. The $\\bar V_{nm} + i\\bar W_{nm} = (R/r)^{n+1}\\bar P_{nm}
(\\sin\\varphi)\\,e^{im\\lambda}$ are polynomials in $x, y, z$ (times powers of $1/r$), computed
with Cunningham's recursion (Montenbruck & Gill 2000, *Satellite Orbits*, §3.2.4–3.2.5) written
for normalised functions. No latitude or longitude is ever formed, so there is no $1/\\cos\\varphi$
factor and the result is regular at the poles. Every recursion and acceleration factor is a ratio
of normalisation constants times the unnormalised integer factor of Montenbruck & Gill, computed
once per degree in exact rational arithmetic on the host.

The central term $-GM\\,r/|r|^3$ is evaluated in closed form (so degree 0 is the point mass to
rounding), and $\\bar C_{00}$ is taken as 1 whatever the array holds.

Units: km, s, km³/s²; acceleration in km/s², in the same body-fixed frame as $r$.
"""

from __future__ import annotations

import functools as ft
import math
from fractions import Fraction
from typing import TYPE_CHECKING

import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, ArrayLike, Float

from .. import checks

if TYPE_CHECKING:  # avoid an import cycle at run time; gravity imports nothing from here
    from ..gravity import GravityField

__all__ = [
    "spherical_harmonics_acceleration",
    "spherical_harmonics_potential",
    "field_acceleration",
    "field_potential",
]


def _norm_sq(n: int, m: int) -> Fraction:
    # Square of the 4π normalisation factor: (2 - δ_m0)(2n + 1)(n - m)!/(n + m)!.
    num = (1 if m == 0 else 2) * (2 * n + 1) * math.factorial(n - m)
    return Fraction(num, math.factorial(n + m))


def _ratio(n: int, m: int, k: int, j: int) -> float:
    # N̄_nm / N̄_kj in exact arithmetic, rounded once: keeps every factor correct to 1 ulp.
    return math.sqrt(_norm_sq(n, m) / _norm_sq(k, j))


@ft.cache
def _factors(degree: int) -> dict[str, np.ndarray]:
    """Host-side constants for a given degree (static, cached)."""
    n1 = degree + 1  # the V/W functions are needed up to degree + 1 for the gradient
    # Column recursion V̄_nm = A_nm (zR/r²) V̄_{n-1,m} − B_nm (R²/r²) V̄_{n-2,m}, for m < n.
    A = np.zeros((n1 + 1, n1 + 1))
    B = np.zeros((n1 + 1, n1 + 1))
    for n in range(1, n1 + 1):
        for m in range(0, n):
            A[n, m] = (2 * n - 1) / (n - m) * _ratio(n, m, n - 1, m)
            if n - 2 >= m:
                B[n, m] = (n + m - 1) / (n - m) * _ratio(n, m, n - 2, m)
    # Sectoral step (V̄ + iW̄)_mm = D_m (x + iy) R/r² (V̄ + iW̄)_{m-1,m-1}.
    D = np.zeros(n1 + 1)
    for m in range(1, n1 + 1):
        D[m] = (2 * m - 1) * _ratio(m, m, m - 1, m - 1)
    # Acceleration factors (Montenbruck & Gill eq. 3.33, normalised), indexed [n, m], n ≤ degree.
    Kp = np.zeros((degree + 1, degree + 1))  # multiplies V̄/W̄_{n+1, m+1}
    Km = np.zeros((degree + 1, degree + 1))  # multiplies V̄/W̄_{n+1, m-1}
    Kz = np.zeros((degree + 1, degree + 1))  # multiplies V̄/W̄_{n+1, m}
    for n in range(degree + 1):
        for m in range(n + 1):
            Kp[n, m] = (1.0 if m == 0 else 0.5) * _ratio(n, m, n + 1, m + 1)
            if m > 0:
                Km[n, m] = 0.5 * (n - m + 2) * (n - m + 1) * _ratio(n, m, n + 1, m - 1)
            Kz[n, m] = (n - m + 1) * _ratio(n, m, n + 1, m)
    # The central term is done in closed form; C̄_00 does not enter the series.
    mask = np.tril(np.ones((degree + 1, degree + 1)))
    mask[0, 0] = 0.0
    mask_s = mask.copy()
    mask_s[:, 0] = 0.0  # S̄_n0 multiplies sin(0·λ) = 0
    return dict(A=A, B=B, D=D, Kp=Kp, Km=Km, Kz=Kz, mask=mask, mask_s=mask_s)


def _check(r, C, S, degree: int) -> None:
    # Static (shape and degree) checks, raised at trace time with a plain ValueError.
    if not isinstance(degree, (int, np.integer)) or isinstance(degree, bool) or degree < 0:
        raise ValueError(f"degree must be a non-negative Python int (static), got {degree!r}")
    if jnp.shape(r) != (3,):
        raise ValueError(
            f"r must have shape (3,) (one body-fixed position in km), got {jnp.shape(r)}; "
            "use jax.vmap for several positions"
        )
    cs, ss = jnp.shape(C), jnp.shape(S)
    if len(cs) != 2 or cs[0] != cs[1] or cs != ss:
        raise ValueError(
            f"C and S must be square arrays of the same shape (N+1, N+1); got {cs} and {ss}"
        )
    if degree > cs[0] - 1:
        raise ValueError(
            f"degree {degree} exceeds the coefficient arrays' maximum degree {cs[0] - 1}; "
            "pass a smaller degree or a larger field"
        )


def _vw(r: Float[Array, "3"], radius, nmax: int) -> Float[Array, "n 2 n"]:
    """V̄_nm and W̄_nm for 0 ≤ m ≤ n ≤ nmax, as an array [n, (V|W), m] (zero for m > n)."""
    f = _factors(nmax - 1)
    x, y, z = r[0], r[1], r[2]
    r2 = x * x + y * y + z * z
    rho = radius / r2  # R/r²
    zr, rr = z * rho, radius * rho  # zR/r², R²/r²
    v0 = radius / jnp.sqrt(r2)
    eye = np.eye(nmax + 1)
    first = jnp.stack([v0 * eye[0], jnp.zeros(nmax + 1)])  # row n = 0: [(V|W), m]

    # One scan over the degree n (the graph, hence compile time, does not grow with degree).
    # The carry holds rows n-1 and n-2 of V̄ and W̄ for all orders m, and the sectoral pair
    # (V̄, W̄)_{n-1,n-1}, advanced by the complex-like factor (x + iy)·R/r²: no angles, so the
    # polar axis (x = y = 0) is an ordinary point.
    def step(carry, inp):
        p1, p2, v, w = carry
        a, b, d, e = inp
        v, w = d * rho * (x * v - y * w), d * rho * (x * w + y * v)
        new = a * zr * p1 - b * rr * p2 + jnp.stack([v * e, w * e])
        return (new, p1, v, w), new

    inputs = (
        jnp.asarray(f["A"][1:]),
        jnp.asarray(f["B"][1:]),
        jnp.asarray(f["D"][1:]),
        jnp.asarray(eye[1:]),
    )
    _, rows = lax.scan(step, (first, jnp.zeros_like(first), v0, jnp.zeros_like(v0)), inputs)
    return jnp.concatenate([first[None], rows])  # [n, (V|W), m]


def spherical_harmonics_acceleration(
    r: Float[ArrayLike, "3"],
    gm: Float[ArrayLike, ""],
    radius: Float[ArrayLike, ""],
    C: Float[ArrayLike, "n n"],
    S: Float[ArrayLike, "n n"],
    degree: int,
    *,
    include_central: bool = True,
) -> Float[Array, "3"]:
    """Gravitational acceleration of a spherical-harmonic field, in the body-fixed frame.

    $$a = \\nabla U,\\quad U = \\frac{GM}{R}\\sum_{n=0}^{N}\\sum_{m=0}^{n}
    \\bar C_{nm}\\bar V_{nm}(r) + \\bar S_{nm}\\bar W_{nm}(r),$$

    with Cunningham's $\\bar V, \\bar W$ recursion (singularity-free; see the module docstring).
    Terms with $n \\le$ `degree` are summed; $\\bar C_{00}$ is taken as 1 and the central term
    is $-GM\\,r/|r|^3$ in closed form. Jittable, vmappable, differentiable in `r`, `gm`, `radius`,
    `C`, `S`.

    **Arguments:**

    - `r`: body-fixed position [km], shape (3,) (vmap for many).
    - `gm`: gravitational parameter [km³/s²].
    - `radius`: reference radius of the coefficients [km].
    - `C`, `S`: fully normalised (4π, no Condon–Shortley phase) coefficients, shape (N+1, N+1),
      indexed `[n, m]`; entries with m > n are ignored.
    - `degree`: static maximum degree and order used, 0 ≤ degree ≤ N.
    - `include_central`: include the point-mass term (default True); False gives the
      perturbation only.

    **Returns:**

    The acceleration [km/s²], shape (3,), in the same body-fixed frame as `r`.
    """
    _check(r, C, S, degree)
    r = jnp.asarray(r, dtype=float)
    r = checks.error_if(
        r, jnp.all(r == 0), "spherical-harmonic gravity evaluated at the body's centre (r = 0)"
    )
    gm = jnp.asarray(gm, dtype=float)
    radius = jnp.asarray(radius, dtype=float)
    r2 = jnp.dot(r, r)
    # One scalar division, then a scaling: the fewest roundings (XLA would turn r/d into
    # r·(1/d) anyway). Eagerly this is bitwise numpy's -(gm/(r²·r))·r.
    central = -(gm / (r2 * jnp.sqrt(r2))) * r if include_central else jnp.zeros(3)
    if degree == 0:
        return central
    f = _factors(degree)
    VW = _vw(r, radius, degree + 1)
    c = jnp.asarray(C, dtype=float)[: degree + 1, : degree + 1] * f["mask"]
    s = jnp.asarray(S, dtype=float)[: degree + 1, : degree + 1] * f["mask_s"]
    # Montenbruck & Gill eq. 3.33: a_x, a_y, a_z combine V̄/W̄ at (n+1, m+1), (n+1, m-1) and
    # (n+1, m). The shifts are applied to the coefficients (not to V̄/W̄), so the position enters
    # through one contraction G·VW: under vmap over positions that is a single matrix product.
    kpc, kps = f["Kp"] * c, f["Kp"] * s
    kmc, kms = (f["Km"] * c)[:, 1:], (f["Km"] * s)[:, 1:]
    kzc, kzs = f["Kz"] * c, f["Kz"] * s

    def at(block, rows, cols):
        # Place `block` into an (N+2, N+2) zero grid at the given offsets (static slices).
        full = jnp.zeros((degree + 2, degree + 2))
        return full.at[rows, cols].set(block)

    up, dn, mid = (slice(1, None), slice(1, None)), (slice(1, None), slice(0, -2)), (
        slice(1, None),
        slice(0, -1),
    )
    gx_v = at(-kpc, *up) + at(kmc, *dn)
    gx_w = at(-kps, *up) + at(kms, *dn)
    gy_v = at(kps, *up) + at(kms, *dn)
    gy_w = at(-kpc, *up) + at(-kmc, *dn)
    gz_v = at(-kzc, *mid)
    gz_w = at(-kzs, *mid)
    G = jnp.stack(
        [
            jnp.stack([gx_v, gx_w], axis=1),
            jnp.stack([gy_v, gy_w], axis=1),
            jnp.stack([gz_v, gz_w], axis=1),
        ]
    )  # [xyz, n, (V|W), m], matching VW's layout
    return central + gm / (radius * radius) * jnp.tensordot(G, VW, axes=3)


def spherical_harmonics_potential(
    r: Float[ArrayLike, "3"],
    gm: Float[ArrayLike, ""],
    radius: Float[ArrayLike, ""],
    C: Float[ArrayLike, "n n"],
    S: Float[ArrayLike, "n n"],
    degree: int,
    *,
    include_central: bool = True,
) -> Float[Array, ""]:
    """Gravitational potential of a spherical-harmonic field (sign: positive, $U = GM/r + …$).

    $$U = \\frac{GM}{r} + \\frac{GM}{R}\\sum_{n=1}^{N}\\sum_{m=0}^{n}
    \\bar C_{nm}\\bar V_{nm}(r) + \\bar S_{nm}\\bar W_{nm}(r),$$

    so that the acceleration is $+\\nabla U$ (`spherical_harmonics_acceleration`).

    **Arguments:** as `spherical_harmonics_acceleration`.

    **Returns:**

    The potential [km²/s²], a scalar.
    """
    _check(r, C, S, degree)
    r = jnp.asarray(r, dtype=float)
    r = checks.error_if(
        r, jnp.all(r == 0), "spherical-harmonic gravity evaluated at the body's centre (r = 0)"
    )
    gm = jnp.asarray(gm, dtype=float)
    radius = jnp.asarray(radius, dtype=float)
    r2 = jnp.dot(r, r)
    central = gm / jnp.sqrt(r2) if include_central else jnp.zeros(())
    if degree == 0:
        return central
    f = _factors(degree)
    VW = _vw(r, radius, degree)
    c = jnp.asarray(C, dtype=float)[: degree + 1, : degree + 1] * f["mask"]
    s = jnp.asarray(S, dtype=float)[: degree + 1, : degree + 1] * f["mask_s"]
    return central + gm / radius * jnp.tensordot(jnp.stack([c, s], axis=1), VW, axes=3)


def field_acceleration(
    field: GravityField,
    r_bf: Float[ArrayLike, "3"],
    *,
    degree: int | None = None,
    include_central: bool = True,
) -> Float[Array, "3"]:
    """Acceleration of a `lumiojax.gravity.GravityField` at a body-fixed position.

    **Arguments:**

    - `field`: the gravity field (its `gm`, `radius`, `C`, `S` are differentiable leaves).
    - `r_bf`: position [km] in the field's body-fixed frame (`field.frame`).
    - `degree`: static degree to use (default: the field's own degree).
    - `include_central`: include the point-mass term (default True).

    **Returns:**

    The acceleration [km/s²] in the field's body-fixed frame, shape (3,).
    """
    return spherical_harmonics_acceleration(
        r_bf,
        field.gm,
        field.radius,
        field.C,
        field.S,
        field.degree if degree is None else degree,
        include_central=include_central,
    )


def field_potential(
    field: GravityField,
    r_bf: Float[ArrayLike, "3"],
    *,
    degree: int | None = None,
    include_central: bool = True,
) -> Float[Array, ""]:
    """Potential [km²/s²] of a `GravityField` at a body-fixed position [km] (see
    `spherical_harmonics_potential`)."""
    return spherical_harmonics_potential(
        r_bf,
        field.gm,
        field.radius,
        field.C,
        field.S,
        field.degree if degree is None else degree,
        include_central=include_central,
    )
