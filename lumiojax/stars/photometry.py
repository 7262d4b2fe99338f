"""Photometry: the Hipparcos magnitude Hp to Johnson V (Bessell 2000).

`v_minus_hp` gives V − Hp as a function of Johnson B−V from Bessell's (2000, PASP 112, 961)
Table 2; `lumiojax.stars.load_catalog` and `Catalog.from_arrays` use it to cut on V.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import ArrayLike

__all__ = ["v_minus_hp", "BV_RANGE"]

# -- Hp -> Johnson V (Bessell 2000) ----------------------------------------------------------------
# Bessell, M. S. 2000, PASP 112, 961, "The Hipparcos and Tycho photometric system passbands",
# Table 2 (B–G main-sequence stars and K–M giants): for BT−VT = −0.25, −0.20, …, 2.00 it lists
# V−VT, Δ(B−V) = (B−V) − (BT−VT) and V−Hp, in mmag. Bessell gives the relation as this table
# (read off a spline through standard-star data), not as a formula.
# fmt: off
_BESSELL_BT_VT = np.round(np.arange(-0.25, 2.0001, 0.05), 3)
_BESSELL_DBV = 1e-3 * np.array([
    31, 21, 11, 5, 2, -5, -10, -17, -20, -21, -23, -25, -25, -26, -30, -35, -45, -51, -60, -68,
    -76, -85, -94, -104, -113, -122, -131, -142, -154, -166, -178, -189, -199, -210, -222, -234,
    -245, -256, -266, -277, -288, -299, -309, -320, -331, -342,
])
_BESSELL_V_HP = 1e-3 * np.array([
    66, 51, 36, 21, 6, -11, -25, -38, -48, -58, -69, -79, -87, -94, -101, -108, -114, -120, -127,
    -131, -134, -137, -142, -147, -151, -155, -158, -157, -160, -162, -164, -166, -166, -165,
    -164, -161, -157, -153, -148, -143, -137, -131, -125, -119, -112, -106,
])
# fmt: on
#: Johnson B−V at Bessell's tabulated points; strictly increasing, so V−Hp is a function of B−V.
_BESSELL_BV = _BESSELL_BT_VT + _BESSELL_DBV
#: Range of Johnson B−V covered by Bessell's Table 2 [mag]: [−0.219, 1.658].
BV_RANGE: tuple[float, float] = (float(_BESSELL_BV[0]), float(_BESSELL_BV[-1]))


def v_minus_hp(b_v: ArrayLike) -> np.ndarray:
    """Johnson V minus Hipparcos Hp as a function of Johnson B−V (Bessell 2000, Table 2).

    V − Hp = f(B − V), with f linearly interpolated in Bessell's (2000, PASP 112, 961) Table 2
    after re-indexing it from BT−VT to Johnson B−V = (BT−VT) + Δ(B−V). The table's second
    differences are below 4 mmag, so linear interpolation adds less than 1 mmag to the
    relation's own scatter (a few hundredths of a magnitude for normal stars; M dwarfs, heavily
    reddened and peculiar stars deviate more, as Bessell notes).

    **Clamping.** The table covers −0.219 ≤ B−V ≤ 1.658. Outside it, B−V is clamped to the
    nearest end (V − Hp = +0.066 mag for bluer, −0.106 mag for redder stars). In hip2.dat B−V
    spans −0.4 to 5.5; the clamped stars are mostly faint red giants and carbon/Mira stars, for
    which no colour relation is better than a few tenths of a magnitude.

    **Known limitation of the input, not of the relation.** The Hp of the two stars with
    Hp < 0 is itself off: Sirius (Hp −1.088, B−V 0.009) comes out at V = −1.10 against the
    ground-based V = −1.46, Canopus at −0.61 against −0.74. Stars with Hp ≥ 0 agree with
    published V to a few hundredths (tests/test_stars.py). Neither error moves a star across a
    V = 6 cut.

    **Arguments:**

    - `b_v`: Johnson B−V colour index [mag], any shape.

    **Returns:**

    V − Hp [mag], numpy float64 of the same shape.
    """
    b_v = np.asarray(b_v, dtype=np.float64)
    # np.interp holds the end values outside the table: exactly the documented clamping.
    return np.interp(b_v, _BESSELL_BV, _BESSELL_V_HP)
