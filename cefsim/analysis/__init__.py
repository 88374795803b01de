"""Phase 2, confidence intervals, FIT/SIL, selective mitigation and reports (SPEC §6–§11)."""

from .ecc import (
    CORRECTED,
    DUE,
    PASSES,
    due_fit,
    ecc_event_counts,
    ecc_event_sdc,
    ecc_outcome,
    ecc_residual,
    run_ecc_phase1,
    word_fit_scores,
)
from .fit import SIL_BOUNDS, fit_rate, sil_level
from .mitigation import (
    BitProbabilities,
    MitigationPlan,
    Ordering,
    bit_probabilities,
    fit_per_probability,
    fit_reduction_curve,
    make_ordering,
    mitigation_plan,
    mitigation_plans,
    placement_map,
    protection_profile,
    structure_fit,
)
from .phase2 import (
    Phase2Counts,
    Phase2Plan,
    estimate,
    group_estimates,
    plan_phase2,
    run_phase2_shard,
)
from .report import assemble_report, build_report, density_figure, density_placement, density_section, render_html
from .sampling import group_sample_sizes, leveugle_n
from .compare import compare_curves, per_accelerator, pool
from .sequential import (
    CefGroups,
    CefRounds,
    GroupTally,
    RoundConfig,
    UniformRounds,
    fi_run_counts,
    margin_report,
    measured_error,
    next_round,
    next_uniform_round,
    paper_m,
    record,
    round_positions,
    run_rounds,
    run_uniform_rounds,
    uniform_margin_report,
    uniform_pairs,
)

__all__ = [
    "SIL_BOUNDS", "BitProbabilities", "MitigationPlan", "Ordering", "Phase2Counts", "Phase2Plan",
    "assemble_report", "bit_probabilities", "build_report", "density_figure", "density_placement", "density_section", "estimate", "fit_per_probability", "fit_rate",
    "fit_reduction_curve", "group_estimates", "group_sample_sizes", "leveugle_n", "make_ordering",
    "mitigation_plan", "mitigation_plans", "placement_map", "plan_phase2", "protection_profile", "render_html",
    "run_phase2_shard", "sil_level", "structure_fit",
    # issue 11
    "CefGroups", "CefRounds", "GroupTally", "RoundConfig", "UniformRounds", "compare_curves", "fi_run_counts",
    "margin_report", "measured_error", "next_round", "next_uniform_round", "paper_m", "per_accelerator", "pool",
    "record", "round_positions", "run_rounds", "run_uniform_rounds", "uniform_margin_report", "uniform_pairs",
    # issue 13
    "CORRECTED", "DUE", "PASSES", "due_fit", "ecc_event_counts", "ecc_event_sdc", "ecc_outcome", "ecc_residual",
    "run_ecc_phase1", "word_fit_scores",
]
