"""Reference trajectories: CR3BP halo family, ephemeris-model continuation, science-cycle arcs."""

from . import cr3bp as cr3bp, halo as halo
from .halo import (
    HaloOrbit as HaloOrbit,
    correct_halo as correct_halo,
    halo_family as halo_family,
    lumio_halo as lumio_halo,
)
