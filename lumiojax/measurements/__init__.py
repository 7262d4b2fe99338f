"""Observables as pure functions of the parameter pytree: two-way range and Doppler (ESTRACK).

Write for one observation, lift with `jax.vmap` over the schedule's epochs and stations, and take
the partials with `jax.jacfwd`::

    obs = lambda p, t, s, k: jnp.where(k == 0, range_2way(p, t, s, **ctx),
                                       doppler_2way(p, t, s, **ctx))
    H = jax.jacfwd(lambda p: jax.vmap(obs, (None, 0, 0, 0))(p, ts, stations, kinds))(p0)

with ``ctx = dict(spacecraft_state=..., eph=..., eo=...)``.
"""

from . import media as media
from .doppler import (
    DOPPLER_SIGMA as DOPPLER_SIGMA,
    PAPER_DOPPLER_SIGMA_HZ as PAPER_DOPPLER_SIGMA_HZ,
    doppler_2way as doppler_2way,
    hz_to_range_rate as hz_to_range_rate,
    range_rate_to_hz as range_rate_to_hz,
    two_way_rows as two_way_rows,
)
from .range import (
    F_X_DOWNLINK as F_X_DOWNLINK,
    F_X_UPLINK as F_X_UPLINK,
    LIGHT_TIME_ITERATIONS as LIGHT_TIME_ITERATIONS,
    RANGE_SIGMA as RANGE_SIGMA,
    TURNAROUND as TURNAROUND,
    LightTime as LightTime,
    consider_sigmas as consider_sigmas,
    default_params as default_params,
    light_time as light_time,
    noise_sigmas as noise_sigmas,
    range_2way as range_2way,
)
