"""Multi-cell upsets (SPEC §15): row layout, event sites, Phase 1 and 2 on events.

``layout`` maps events to flips, ``engine`` is Phase 1 (golden path and fast engine),
``export`` writes ``events-<A>.parquet``. Phase 2 per event size and the MCU FIT live in
:mod:`cefsim.analysis.event_sdc`, SEC-DED per word in :mod:`cefsim.analysis.ecc`.
"""

from .engine import (
    EventPhase1Result,
    bit_cef,
    candidate_events,
    event_effects,
    flip_effects,
    golden_event_effect,
    golden_flip_effect,
    run_event_phase1,
)
from .export import EventsParquetWriter, write_events_parquet
from .layout import (
    MAX_EVENT_SIZE,
    MAX_INTERLEAVE,
    EventLayout,
    all_events,
    event_counts,
    event_flips,
    event_layout,
    events_touching,
    valid_events,
)

__all__ = [
    "MAX_EVENT_SIZE", "MAX_INTERLEAVE", "EventLayout", "EventPhase1Result", "all_events", "bit_cef",
    "candidate_events", "event_counts", "event_effects", "event_flips", "event_layout", "events_touching",
    "flip_effects", "golden_event_effect", "golden_flip_effect", "run_event_phase1", "valid_events",
    "EventsParquetWriter", "write_events_parquet",
]
