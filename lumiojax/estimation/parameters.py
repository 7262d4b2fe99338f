r"""Named estimation parameters: a priori sigma, role (solve-for / consider / ignored) and scope.

A Jacobian $H = \partial h/\partial p$ of lumiojax has one column per scalar parameter, named by
`lumiojax.propagation.flatten_names` (``"y0[0]"``, ``"gm.moon"``, ``"stochastic[3,1]"``, …).
A `ParameterSet` is the filter's view of those columns: for every flat name it holds

- an *a priori* standard deviation $\sigma_j$ (internal units: km, km/s, km/s², km³/s², rad, s);
- a *role*: ``"solve"`` (estimated), ``"consider"`` (not estimated, its uncertainty is mapped into
  the solve-for covariance) or ``"ignore"`` (treated as perfectly known);
- a *scope*: ``"local"`` (one copy per arc) or ``"global"`` (shared by all arcs: the same star
  seen in two arcs is one parameter).

Everything here runs on the host at set-up (numpy, no jit); the arrays it produces (`sigma`,
index arrays) are what the pure JAX cores of `batch`, `consider` and `mapping` take, so that a
sweep over sigmas is a `jax.vmap` over arrays.

**Name scheme** (used by `lumio_table3`; measurement modules should name their parameters the
same way so that their Jacobian columns are recognised):

| name | meaning | unit |
|---|---|---|
| ``y0[i]``, i = 0…5 | initial geocentric ICRF state of the arc | km, km/s |
| ``srp_scale`` | SRP scale factor | – |
| ``stochastic[k,j]`` | stochastic acceleration of batch k, body axis j | km/s² |
| ``moon_radius`` | Moon mean-radius offset (one per arc) | km |
| ``gm.moon``, ``gm.earth`` | gravitational parameters (other ``gm.*``: ignored) | km³/s² |
| ``star.<HIP>.ra``, ``star.<HIP>.dec`` | tangent-plane offsets of a star direction along α* (east, i.e. Δα cos δ) and δ (north) | rad |
| ``station.<NAME>[i]`` | station ITRS position offset, i = 0…2 | km |
| ``trop_wet.<NAME>``, ``trop_dry.<NAME>`` | zenith troposphere delay biases | km |
| ``iono_day.<NAME>``, ``iono_night.<NAME>`` | ionosphere delay biases | km |
| ``eop.xp``, ``eop.yp`` | polar-motion offsets | rad |
| ``eop.ut1`` | UT1 offset | s |

**Patterns.** `ParameterSet.with_role` and friends take glob patterns on the flat names in
which only ``*`` (any run of characters) and ``?`` (one character) are wild; brackets are
literal, so ``"y0[0]"`` names exactly that column and ``"stochastic[*"`` every stochastic one.
"""  # noqa: E501 (a Markdown table row above cannot be wrapped)

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Iterable, Sequence

import numpy as np

from ..lumio import BASELINE

__all__ = [
    "Parameter",
    "ParameterSet",
    "lumio_table3",
    "TABLE3",
    "PAPER_STAR_SIGMA_RAD",
    "HIPPARCOS_STAR_SIGMA_RAD",
    "catalogue_star_sigma",
    "ROLES",
    "SCOPES",
]

ROLES = ("solve", "consider", "ignore")
SCOPES = ("local", "global")

_DEG = math.pi / 180.0
_MAS = math.pi / (180.0 * 3600.0 * 1000.0)

#: The paper's Table 3 (Banzi, Lasagni Manghi & Zannoni, AAS 25-744) in internal units, from
#: the one statement of the baseline, `lumio.BASELINE` (`Scenario.table3`).
TABLE3: dict[str, float] = BASELINE.table3()

#: The paper's star-direction sigma per axis, 8.54e-4° = 3.07″, in rad.
PAPER_STAR_SIGMA_RAD: float = TABLE3["star_deg"] * _DEG
#: A representative Hipparcos 2 (van Leeuwen 2007) position sigma per axis for V < 6 stars,
#: 1 mas, in rad: the catalogue's own formal errors at J1991.25 are 0.1–1 mas for such stars.
#: Use `catalogue_star_sigma` to propagate a star's own errors to the mission epoch instead.
HIPPARCOS_STAR_SIGMA_RAD: float = 1.0 * _MAS


def catalogue_star_sigma(
    e_pos_mas: np.ndarray, e_pm_mas_yr: np.ndarray, years_from_catalogue_epoch: float
) -> np.ndarray:
    r"""A catalogue position sigma propagated to the observation epoch, in rad.

    $\sigma(t) = \sqrt{\sigma_0^2 + (\Delta t\,\sigma_\mu)^2}$ per axis (α* or δ), neglecting the
    catalogue's position–proper-motion correlations (small for Hipparcos 2).

    **Arguments:**

    - `e_pos_mas`: position standard errors at the catalogue epoch [mas] (α* = α cos δ, or δ).
    - `e_pm_mas_yr`: proper-motion standard errors [mas/yr], same shape.
    - `years_from_catalogue_epoch`: Δt [Julian years] (e.g. 2028.0 − 1991.25).

    **Returns:**

    The sigmas [rad], same shape as the inputs.
    """
    e0 = np.asarray(e_pos_mas, dtype=float)
    ep = np.asarray(e_pm_mas_yr, dtype=float)
    if e0.shape != ep.shape:
        raise ValueError(f"e_pos_mas {e0.shape} and e_pm_mas_yr {ep.shape} must have one shape")
    if np.any(~np.isfinite(e0)) or np.any(e0 < 0) or np.any(~np.isfinite(ep)) or np.any(ep < 0):
        raise ValueError("catalogue errors must be finite and non-negative [mas, mas/yr]")
    return np.hypot(e0, years_from_catalogue_epoch * ep) * _MAS


def _glob_regex(pattern: str) -> re.Pattern:
    # Only * and ? are wild: brackets appear literally in names such as "y0[0]".
    rx = re.escape(pattern).replace(r"\*", ".*").replace(r"\?", ".")
    return re.compile(rf"\A{rx}\Z")


@dataclasses.dataclass(frozen=True)
class Parameter:
    """One named parameter or a block of them (a spec; `ParameterSet` holds the flat view).

    **Arguments:**

    - `name`: the name, or the prefix of an array block: a block of shape ``(6,)`` named
      ``"y0"`` gives the flat names ``y0[0]`` … ``y0[5]``, one of shape ``(k, 3)`` gives
      ``stochastic[i,j]`` (the `flatten_names` convention); shape ``()`` gives ``name`` itself.
    - `sigma`: a priori standard deviation(s) in internal units, broadcast to `shape`; must be
      positive and finite unless the role is ``"ignore"``.
    - `role`: ``"solve"``, ``"consider"`` or ``"ignore"``.
    - `scope`: ``"local"`` (per arc) or ``"global"`` (shared by all arcs).
    - `shape`: the block's shape (default scalar).
    """

    name: str
    sigma: float | Sequence[float] | np.ndarray
    role: str = "solve"
    scope: str = "local"
    shape: tuple[int, ...] = ()

    def __post_init__(self):
        if self.role not in ROLES:
            raise ValueError(f"parameter {self.name!r}: role {self.role!r} is not one of {ROLES}")
        if self.scope not in SCOPES:
            raise ValueError(
                f"parameter {self.name!r}: scope {self.scope!r} is not one of {SCOPES}"
            )
        object.__setattr__(self, "shape", tuple(int(s) for s in self.shape))
        try:
            s = np.broadcast_to(np.asarray(self.sigma, dtype=float), self.shape)
        except ValueError:
            raise ValueError(
                f"parameter {self.name!r}: sigma of shape {np.shape(self.sigma)} does not "
                f"broadcast to the block shape {self.shape}"
            ) from None
        if self.role != "ignore":
            _check_sigma(s, self.name)

    @property
    def names(self) -> list[str]:
        """The flat names of this block, in `flatten_names` (C) order."""
        if self.shape == ():
            return [self.name]
        idx = np.indices(self.shape).reshape(len(self.shape), -1).T
        return [f"{self.name}[{','.join(map(str, i))}]" for i in idx]

    @property
    def sigmas(self) -> np.ndarray:
        """The a priori sigmas flattened in the order of `names`."""
        return np.broadcast_to(np.asarray(self.sigma, dtype=float), self.shape).ravel().copy()


def _check_sigma(s: np.ndarray, what: str) -> None:
    bad = ~np.isfinite(s) | (s <= 0)
    if np.any(bad):
        raise ValueError(
            f"a priori sigma of {what!r} must be positive and finite, got "
            f"{np.asarray(s).ravel()[np.asarray(bad).ravel()][:3]}; give the standard deviation "
            "in internal units (km, km/s, rad, s), or set the role to 'ignore'"
        )


@dataclasses.dataclass(frozen=True)
class ParameterSet:
    """The flat, named parameter vector of the filter: one entry per Jacobian column.

    Build it from `Parameter` specs (``ParameterSet.from_parameters([...])``) or with
    `lumio_table3`. It is immutable: the ``with_*`` methods return a new set.

    **Fields:**

    - `names`: flat names (unique).
    - `sigma`: (n,) a priori sigmas [internal units].
    - `roles`, `scopes`: per-name role and scope strings.
    - `limb_sigma`: for the per-event limb-height shape model, the limb-height sigma [km] that
      `covariance_analysis` turns into extra occultation-timing noise $\\sigma/|dE/dt|$;
      ``None`` when the shape is modelled by a solve-for radius only.
    """

    names: tuple[str, ...]
    sigma: np.ndarray
    roles: tuple[str, ...]
    scopes: tuple[str, ...]
    limb_sigma: float | None = None

    def __post_init__(self):
        n = len(self.names)
        sig = np.asarray(self.sigma, dtype=float).reshape(-1)
        object.__setattr__(self, "sigma", sig)
        if not (sig.size == len(self.roles) == len(self.scopes) == n):
            raise ValueError(
                f"ParameterSet: {n} names, {sig.size} sigmas, {len(self.roles)} roles and "
                f"{len(self.scopes)} scopes; give one of each per name"
            )
        if len(set(self.names)) != n:
            dup = sorted({x for x in self.names if self.names.count(x) > 1})
            raise ValueError(f"ParameterSet: duplicate parameter names {dup[:5]}")
        for r in set(self.roles):
            if r not in ROLES:
                raise ValueError(f"ParameterSet: role {r!r} is not one of {ROLES}")
        for s in set(self.scopes):
            if s not in SCOPES:
                raise ValueError(f"ParameterSet: scope {s!r} is not one of {SCOPES}")
        active = np.array([r != "ignore" for r in self.roles], dtype=bool)
        if np.any(active):
            for j in np.flatnonzero(active & (~np.isfinite(sig) | (sig <= 0))):
                _check_sigma(sig[j : j + 1], self.names[j])
        if self.limb_sigma is not None and not (
            math.isfinite(self.limb_sigma) and self.limb_sigma > 0
        ):
            raise ValueError(f"limb_sigma must be positive and finite [km], got {self.limb_sigma}")

    # -- construction ----------------------------------------------------------------------------

    @classmethod
    def from_parameters(
        cls, parameters: Iterable[Parameter], limb_sigma: float | None = None
    ) -> ParameterSet:
        """Flatten `Parameter` specs, in the given order, into a set."""
        names, sig, roles, scopes = [], [], [], []
        for p in parameters:
            nm = p.names
            names += nm
            sig.append(p.sigmas)
            roles += [p.role] * len(nm)
            scopes += [p.scope] * len(nm)
        sigma = np.concatenate(sig) if sig else np.zeros(0)
        return cls(tuple(names), sigma, tuple(roles), tuple(scopes), limb_sigma)

    def __len__(self) -> int:
        return len(self.names)

    # -- look-ups --------------------------------------------------------------------------------

    def match(self, pattern: str) -> np.ndarray:
        """Indices of the names matching a glob `pattern` (``*``, ``?`` wild; brackets literal).

        Raises `ValueError` when nothing matches (a typo must not pass silently).
        """
        rx = _glob_regex(pattern)
        idx = np.array([j for j, n in enumerate(self.names) if rx.match(n)], dtype=int)
        if idx.size == 0:
            some = ", ".join(self.names[:8]) + (" …" if len(self.names) > 8 else "")
            raise ValueError(
                f"unknown parameter pattern {pattern!r}: it matches none of the {len(self)} "
                f"names ({some}); only * and ? are wild, brackets are literal"
            )
        return idx

    def index(self, role: str | None = None, scope: str | None = None) -> np.ndarray:
        """Column indices (int array) with the given role and/or scope, in set order."""
        if role is not None and role not in ROLES:
            raise ValueError(f"role {role!r} is not one of {ROLES}")
        if scope is not None and scope not in SCOPES:
            raise ValueError(f"scope {scope!r} is not one of {SCOPES}")
        return np.array(
            [
                j
                for j in range(len(self))
                if (role is None or self.roles[j] == role)
                and (scope is None or self.scopes[j] == scope)
            ],
            dtype=int,
        )

    @property
    def solve_idx(self) -> np.ndarray:
        """Indices of the solve-for columns."""
        return self.index("solve")

    @property
    def consider_idx(self) -> np.ndarray:
        """Indices of the consider columns."""
        return self.index("consider")

    def names_of(self, idx: Sequence[int] | np.ndarray) -> tuple[str, ...]:
        """The names at the given indices."""
        return tuple(self.names[int(j)] for j in np.asarray(idx, dtype=int))

    # -- reconfiguration -------------------------------------------------------------------------

    def _replace(self, **kw) -> ParameterSet:
        return dataclasses.replace(self, **kw)

    def with_role(self, pattern: str | Sequence[str], role: str) -> ParameterSet:
        """A copy with every name matching `pattern` (glob, or a list of globs) moved to `role`."""
        if role not in ROLES:
            raise ValueError(f"role {role!r} is not one of {ROLES}")
        roles = list(self.roles)
        for j in self._matches(pattern):
            roles[j] = role
        return self._replace(roles=tuple(roles))

    def with_scope(self, pattern: str | Sequence[str], scope: str) -> ParameterSet:
        """A copy with every name matching `pattern` given `scope` (``"local"``/``"global"``)."""
        if scope not in SCOPES:
            raise ValueError(f"scope {scope!r} is not one of {SCOPES}")
        scopes = list(self.scopes)
        for j in self._matches(pattern):
            scopes[j] = scope
        return self._replace(scopes=tuple(scopes))

    def with_sigma(self, pattern: str | Sequence[str], sigma: float) -> ParameterSet:
        """A copy with the a priori sigma of every name matching `pattern` set to `sigma`."""
        sig = self.sigma.copy()
        sig[self._matches(pattern)] = sigma
        return self._replace(sigma=sig)

    def with_limb_sigma(self, limb_sigma: float | None) -> ParameterSet:
        """A copy with the per-event limb-height sigma [km] set (``None``: no limb noise)."""
        return self._replace(limb_sigma=limb_sigma)

    def _matches(self, pattern: str | Sequence[str]) -> np.ndarray:
        pats = [pattern] if isinstance(pattern, str) else list(pattern)
        return np.unique(np.concatenate([self.match(p) for p in pats]))

    def select(self, names: Sequence[str], unknown: str = "error") -> ParameterSet:
        """The set re-ordered to the Jacobian columns `names` (e.g. from `flatten_names`).

        Parameters of the set absent from `names` are dropped (they do not affect those
        measurements). A column absent from the set is an error with ``unknown="error"``
        (default: a typo in a parameter name must not pass silently) or an ignored parameter
        with ``unknown="ignore"``.
        """
        if unknown not in ("error", "ignore"):
            raise ValueError(f"unknown={unknown!r}: use 'error' or 'ignore'")
        pos = {n: j for j, n in enumerate(self.names)}
        missing = [n for n in names if n not in pos]
        if missing and unknown == "error":
            raise ValueError(
                f"{len(missing)} Jacobian column(s) are not in the parameter set, e.g. "
                f"{missing[:5]}; add them (Parameter or lumio_table3 arguments) or pass "
                "unknown='ignore'"
            )
        if len(set(names)) != len(names):
            raise ValueError("select: duplicate column names")
        sig, roles, scopes = [], [], []
        for n in names:
            j = pos.get(n)
            sig.append(self.sigma[j] if j is not None else 0.0)
            roles.append(self.roles[j] if j is not None else "ignore")
            scopes.append(self.scopes[j] if j is not None else "local")
        return ParameterSet(tuple(names), np.asarray(sig), tuple(roles), tuple(scopes),
                            self.limb_sigma)

    def summary(self) -> str:
        """A short text table: count of names per (role, scope)."""
        lines = []
        for r in ROLES:
            for s in SCOPES:
                k = self.index(r, s).size
                if k:
                    lines.append(f"{r:8s} {s:6s} {k:5d}")
        return "\n".join(lines)


def lumio_table3(
    n_batches: int,
    star_ids: Sequence[int | str] = (),
    stations: Sequence[str] = (),
    *,
    star_sigma: str = "hipparcos",
    star_catalogue_sigmas: np.ndarray | None = None,
    shape_model: str = "limb",
    moon_radius_sigma: float = TABLE3["moon_radius_km"],
    ignored: Sequence[str] = ("gm.sun", "gm.mercury", "gm.venus", "gm.mars", "gm.jupiter",
                              "gm.saturn", "gm.uranus", "gm.neptune"),
) -> ParameterSet:
    r"""The paper's Table 3 as a `ParameterSet` (one arc's local block plus the global block).

    Local solve-for: ``y0`` (100 km, 0.1 km/s), ``srp_scale`` (1.0), ``stochastic[k,j]``
    (1e-12 km/s², `n_batches` × 3); global consider: ``gm.moon`` (1.4e-4 km³/s²), ``gm.earth``
    (5e-4 km³/s²), star directions, station positions (0.1 m), troposphere wet/dry (0.04 m),
    ionosphere day/night (0.55/0.6 m) per station, EOP (15e-9 rad, 25e-5 s). The Sun's and
    planets' GMs, absent from Table 3, are ``"ignore"``. Any entry can be moved afterwards with
    `ParameterSet.with_role`.

    Two modelling choices decide whether the paper's published numbers come out:

    - `star_sigma`: ``"hipparcos"`` (default) uses the catalogue's own sigmas
      (`star_catalogue_sigmas`, else `HIPPARCOS_STAR_SIGMA_RAD` = 1 mas per axis);
      ``"paper"`` uses Table 3's 8.54e-4° = 3.07″ per axis. The default is the catalogue value
      because 3″ (1.5e-5 rad) as a consider parameter shifts each shadow cylinder by ~0.9 km
      at LUMIO's ~60 000 km from the Moon, i.e. several seconds of event time at the
      ~0.1–0.3 km/s crossing speed: it would dominate the 1 s timing noise and inflate the
      consider sigmas several-fold, which the paper's published results do not show. The
      paper's value stays available so that its effect can be reported.
    - `shape_model`: ``"limb"`` (default) models the Moon's shape error as an independent
      limb-height error per event (local topography), i.e. extra timing noise
      $\sigma_{shape}/|dE/dt|$ per occultation (`ParameterSet.limb_sigma` =
      `moon_radius_sigma`); ``moon_radius`` is then present but ``"ignore"``.
      ``"radius"`` is Table 3 literally: one local solve-for radius per arc. The default is the
      per-event model because a single solve-for radius is pinned by the events themselves to
      ~10 m, so results would hardly depend on its a priori, whereas the paper's Table 5 shows
      them depending on the shape sigma the way the per-event model does.

    **Arguments:**

    - `n_batches`: number of 8-h stochastic batches of the arc.
    - `star_ids`: catalogue identifiers (Hipparcos numbers) of the stars observed.
    - `stations`: station names (e.g. ``("CEBREROS", "MALARGUE", "NEW_NORCIA", "KOUROU")``).
    - `star_sigma`: ``"hipparcos"`` or ``"paper"`` (above).
    - `star_catalogue_sigmas`: optional (n_stars, 2) sigmas [rad] of (α*, δ) per star, e.g. from
      `catalogue_star_sigma`; only with ``star_sigma="hipparcos"``.
    - `shape_model`: ``"limb"`` or ``"radius"`` (above).
    - `moon_radius_sigma`: the shape sigma [km] (Table 3: 0.1 km).
    - `ignored`: names included with role ``"ignore"`` so that Jacobian columns for them are
      recognised.

    **Returns:**

    A `ParameterSet`.
    """
    if int(n_batches) < 0:
        raise ValueError(f"n_batches must be >= 0, got {n_batches}")
    if star_sigma not in ("hipparcos", "paper"):
        raise ValueError(f"star_sigma={star_sigma!r}: use 'hipparcos' or 'paper'")
    if shape_model not in ("limb", "radius"):
        raise ValueError(f"shape_model={shape_model!r}: use 'limb' or 'radius'")
    t = TABLE3
    n_stars = len(star_ids)
    if star_sigma == "paper":
        if star_catalogue_sigmas is not None:
            raise ValueError("star_catalogue_sigmas is only used with star_sigma='hipparcos'")
        ss = np.full((n_stars, 2), PAPER_STAR_SIGMA_RAD)
    elif star_catalogue_sigmas is None:
        ss = np.full((n_stars, 2), HIPPARCOS_STAR_SIGMA_RAD)
    else:
        ss = np.asarray(star_catalogue_sigmas, dtype=float)
        if ss.shape != (n_stars, 2):
            raise ValueError(
                f"star_catalogue_sigmas has shape {ss.shape}; expected ({n_stars}, 2): one "
                "(alpha*, delta) pair [rad] per star"
            )
    ps = [
        Parameter("y0", [t["position_km"]] * 3 + [t["velocity_km_s"]] * 3, shape=(6,)),
        Parameter("srp_scale", t["srp_scale"]),
        Parameter("stochastic", t["stochastic_km_s2"], shape=(int(n_batches), 3)),
        Parameter(
            "moon_radius", moon_radius_sigma, role="solve" if shape_model == "radius" else "ignore"
        ),
        Parameter("gm.moon", t["gm_moon_km3_s2"], "consider", "global"),
        Parameter("gm.earth", t["gm_earth_km3_s2"], "consider", "global"),
    ]
    for k, hip in enumerate(star_ids):
        ps.append(Parameter(f"star.{hip}.ra", ss[k, 0], "consider", "global"))
        ps.append(Parameter(f"star.{hip}.dec", ss[k, 1], "consider", "global"))
    for st in stations:
        ps += [
            Parameter(f"station.{st}", t["station_km"], "consider", "global", shape=(3,)),
            Parameter(f"trop_wet.{st}", t["trop_wet_km"], "consider", "global"),
            Parameter(f"trop_dry.{st}", t["trop_dry_km"], "consider", "global"),
            Parameter(f"iono_day.{st}", t["iono_day_km"], "consider", "global"),
            Parameter(f"iono_night.{st}", t["iono_night_km"], "consider", "global"),
        ]
    ps += [
        Parameter("eop.xp", t["pole_rad"], "consider", "global"),
        Parameter("eop.yp", t["pole_rad"], "consider", "global"),
        Parameter("eop.ut1", t["ut1_s"], "consider", "global"),
    ]
    ps += [Parameter(n, 0.0, "ignore", "global") for n in ignored]
    return ParameterSet.from_parameters(
        ps, limb_sigma=moon_radius_sigma if shape_model == "limb" else None
    )
