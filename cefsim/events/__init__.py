"""Multi-cell upsets (SPEC §15): row layout, event sites, Phase 1 and 2 on events.

``layout`` maps events to flips, ``engine`` is Phase 1 (golden path and fast engine),
``sdc`` is Phase 2 per event size and the MCU FIT, ``export`` writes
``events-<A>.parquet``. SEC-DED per word lives in :mod:`cefsim.analysis.ecc`.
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
from .sdc import EventSdcCounts, event_sdc_counts, flip_sdc_counts, mcu_fit, p_sdc_by_size, sample_event_rows

__all__ = [
    "MAX_EVENT_SIZE", "MAX_INTERLEAVE", "EventLayout", "EventPhase1Result", "all_events", "bit_cef",
    "candidate_events", "event_counts", "event_effects", "event_flips", "event_layout", "events_touching",
    "flip_effects", "golden_event_effect", "golden_flip_effect", "run_event_phase1", "valid_events",
    "EventSdcCounts", "EventsParquetWriter", "event_sdc_counts", "flip_sdc_counts", "mcu_fit", "p_sdc_by_size",
    "sample_event_rows", "write_events_parquet",
]
