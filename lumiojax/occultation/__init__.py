r"""Lunar occultations of stars: the event function, the search over a catalogue, event times.

Split by concept:

- `lumiojax.occultation.geometry`: the Moon–observer geometry (light time, the distance of
  the Moon's centre from the ray to the star) and the event function $E(t) = \rho - \xi$;
- `lumiojax.occultation.event`: the event time $t^*$ by bisection on a bracket and its
  implicit-function-theorem derivative (`event_time`, `occultation_time`, grazing events);
- `lumiojax.occultation.search`: `find_events` over a catalogue and an arc, and its `Events`
  (ingress and egress sign convention).

`Star` and `star_from_catalog` live in `lumiojax.stars` and are re-exported here.
"""

from ..stars import Star as Star, star_from_catalog as star_from_catalog
from .event import (
    GRAZE_THRESHOLD as GRAZE_THRESHOLD,
    EventTime as EventTime,
    event_time as event_time,
    occultation_time as occultation_time,
)
from .geometry import event_function as event_function, light_time as light_time
from .search import (
    EGRESS as EGRESS,
    INGRESS as INGRESS,
    Events as Events,
    find_events as find_events,
)

__all__ = [
    "Star",
    "star_from_catalog",
    "event_function",
    "light_time",
    "find_events",
    "Events",
    "EventTime",
    "event_time",
    "occultation_time",
    "INGRESS",
    "EGRESS",
    "GRAZE_THRESHOLD",
]
