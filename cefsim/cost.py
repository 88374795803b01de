"""Cost model and admission (SPEC §13): what a campaign will cost, before anything runs.

:func:`estimate` predicts from the spec alone the fault sites, Phase-1 rows, FI runs,
CPU seconds (on the machine that measured the model), peak bytes per process and stored
bytes of a campaign; :func:`admit` refuses one over a deployment's :class:`Budgets`.

Pure and light: standard-library math (no NumPy) and the coefficients in ``cost_model.json``
(package data, written by ``bench/calibrate_cost.py``), so the API can call it without
importing the simulator. How each quantity is modelled:

- Voxels per motion ``v`` (per robot): ``G³·(a₀ + a₁·x) + G²·(b₀ + b₁·x) + c·G`` with
  ``x = (motions / poses²)^(1/dof)`` ∝ the mean C-space length of the roadmap's edges
  (the ``M`` shortest of ``P²/2`` pairs): the ``G³`` terms are the links' volume and
  the volume they sweep, the ``G²`` terms the conservative voxelization's surface layer.
  Fitted on 256 … 16,384 poses and G = 8 … 128. A robot without calibration takes the
  largest coefficient of the calibrated robots (conservative; all are in grid units).
- A2 boxes and octree nodes per motion: power laws in ``v`` per robot.
- Fault sites (SPEC §4): A1 ``v·3k``, A2 ``boxes·6k``, A3/A3_scaled ``2^a·(16+a)``,
  A4 ``G³`` bits per motion.
- Phase-1 rows (sites with CEF or CS volume > 0): a measured share per accelerator of
  the sites that can have an effect (A1 all, A2 all, A3 the used nodes' bits, A4 one per
  swept voxel).
- FI runs (Phase 2 evaluations, all densities): exhaustive ``rows·E``; cef-aware
  ``Σ_h min(N_h, n(N_h))·E`` over ``H = a·rows^b`` equal CEF groups (``a``, ``b`` per
  accelerator fitted to the measured plans, paper scale included; with a given ``M`` the
  non-empty groups); uniform Leveugle on ``sites·E`` pairs. A relative margin (SPEC §6)
  samples in rounds after that pilot: ``fi_runs``/``cpu_seconds`` price the pilot times the
  growth measured on paper-scale campaigns of the mode, accelerator and grid
  (``rounds_growth``; an accelerator or grid not measured is priced at the cap), and
  ``fi_runs_max``/``cpu_seconds_max`` the rounds' cap (``pilot ×
  SEQUENTIAL_GROWTH^(max_rounds−1)``, at most the population and ``max_fi_runs``), the
  bound no pilot can tighten before it has run.
- CPU seconds: per step, a non-negative linear model in sizes (poses, swept voxels,
  obstacle voxels, fault sites, rows, FI runs, environment × motion and environment ×
  swept-voxel products), coefficients per robot (sweep), accelerator and mode where
  kernels differ; cef-aware Phase 2 of A1/A2/A4 per density in the kernel regime the
  engine picks (environment bitsets for few bits per motion, else an environment pass),
  times a measured factor per grid above G = 32 (:func:`phase2_grid_factor`); sweep and
  Phase-2 terms scaled to paper-scale runs (``bench/calibrate_cost.py --rescale-*``).
- Peak bytes per process: a fixed process base plus bytes per resident item (swept
  voxels, obstacle voxels, words, rows, sampled sites). ``layout="sharded"`` (SPEC §13,
  how the steps run, what admission uses): the larger of a shard process (whole motion
  set and image, the biggest shard's voxels and rows — :data:`SHARD_SKEW` × the mean
  shard —, one density's environments), a report process (motion set, per-word
  arrays, one report block's rows) and the bundle's (motion set, image, the bits
  export's working set per report block); coefficients ``memory.per_item_sharded``, the
  per-word one measured at paper scale (PUMA 761 × A1, docs/DECISIONS.md), the bits
  export's per row at jaco2 × A2 paper scale (256 B/row, same document);
  ``layout="whole"``: every row in one process, the former layout.
- Stored bytes: motion set, environments, image, Phase-1 rows (16 B/row), plans,
  counts and the bundle, bytes per item fitted to what the artifacts serialize to.
- Multi-cell upsets (SPEC §15, ``fault_model: mcu``): the whole single-bit campaign plus
  event sites counted from the layout (:func:`event_sites`), event rows a measured share
  of them, event Phase 2 runs as ``cefsim.mcu`` sizes them (sizes ≥ 2: size 1 is the single
  bits, measured by the single-bit Phase 2); CPU of the event + SEC-DED
  Phase 1 as the single-bit Phase 1 per fault site times the per-event ratio measured by
  ``bench/mcu.py`` per accelerator and interleave (``mcu`` in the model file), event
  Phase 2 and the report's event passes per run / per row, peak and stored bytes per
  event row. An accelerator not measured takes the largest measured value
  (``mcu_model: "fallback"``).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from .errors import ParameterError

CALIBRATED_ROBOTS = ("jaco2", "puma761", "al5d")
ACCELERATORS = ("A1", "A2", "A3", "A3_scaled", "A4")
MODES = ("exhaustive", "cef-aware", "uniform")
MODEL_PATH = Path(__file__).with_name("cost_model.json")

DEFAULT_ADDRESS_BITS = 8
# Sequential Phase-2 rounds (SPEC §6; cefsim.analysis.sequential): round 0 is the
# single-shot Leveugle plan, each later round at most SEQUENTIAL_GROWTH × the sample so
# far, at most max_rounds rounds and max_fi_runs runs. A relative margin is modelled at
# that cap (the sample a pilot cannot bound in advance); an absolute one at round 0.
SEQUENTIAL_GROWTH = 4.0
DEFAULT_MAX_ROUNDS = 10
# Motions are sorted by length, so the last shard sweeps more voxels than the mean one.
SHARD_SKEW = 1.25  # measured at paper scale: last 1/64 of the motions 1.03-1.04× the mean voxels
# Service defaults (services.config.Settings.shard_motions / max_shards).
SHARD_MOTIONS = 512
MAX_SHARDS = 64
# A worker process keeps a Phase 1 whose decoded parts (16 B a row) all fit in this
# (services.config.Settings.part_cache_bytes); the report keeps its first models in
# memory for the curves' pass (cefsim.analysis.mitigation.ModelSpill).
PART_CACHE_BYTES = 256 << 20
ROW_BYTES = 16
SPILL_MEMORY_BYTES = 64 << 20

STEPS = ("motion_set", "environments", "image", "phase1", "plan", "phase2", "report", "bundle")
_PRESET_PERCENT = {"D1": 1.0, "D2": 2.0, "D3": 3.0, "D4": 4.0}
_GIB = 2**30


@dataclass(frozen=True)
class CostEstimate:
    """Predicted cost of one campaign (SPEC §13). ``dominant`` names the factor that
    dominates its CPU time (``"fi_runs"``, ``"fault_sites"``, ``"swept_voxels"``,
    ``"environments"``, ``"phase1_rows"``, and for mcu campaigns ``"event_sites"``,
    ``"mcu_fi_runs"`` or ``"event_rows"``)."""

    fault_sites: int
    phase1_rows: int
    fi_runs: int
    cpu_seconds: float
    peak_bytes: int
    stored_bytes: int
    dominant: str
    # detail: how the figures arise (not needed to code against the estimate)
    swept_voxels: int = 0
    fi_runs_phase1: int = 0
    fi_runs_round0: int = 0
    # a relative margin's rounds at their cap (max_rounds, growth per round, max_fi_runs)
    fi_runs_max: int = 0
    cpu_seconds_max: float = 0.0
    peak_layout: str = "sharded"
    peak_bytes_whole: int = 0
    voxel_model: str = "calibrated"
    # SPEC §15 mcu campaigns: event sites (their Phase 1 runs), event rows (C ≠ ∅), the
    # event Phase 2 runs (unprotected + SEC-DED, all densities); 0 for single bit flips
    event_sites: int = 0
    event_rows: int = 0
    mcu_fi_runs: int = 0
    mcu_model: str = ""
    cpu_by_step: tuple[tuple[str, float], ...] = field(default=())
    stored_by_part: tuple[tuple[str, int], ...] = field(default=())
    peak_by_part: tuple[tuple[str, int], ...] = field(default=())

    def to_dict(self) -> dict:
        out = asdict(self)
        out["cpu_by_step"] = {k: round(v, 3) for k, v in self.cpu_by_step}
        out["stored_by_part"] = dict(self.stored_by_part)
        out["peak_by_part"] = dict(self.peak_by_part)
        out["cpu_seconds"] = round(self.cpu_seconds, 3)
        out["cpu_seconds_max"] = round(self.cpu_seconds_max, 3)
        out["model"] = {"calibrated_on": load_model().get("machine", {}), "error": load_model().get("error", {})}
        return out


@dataclass(frozen=True)
class Budgets:
    """A deployment's per-campaign limits: CPU seconds, stored bytes, and bytes per process."""

    cpu_seconds: float
    stored_bytes: int
    memory_bytes: int


# Defaults of the service's CEF_MAX_CPU_SECONDS, CEF_MAX_STORED_BYTES and
# CEF_MEMORY_BUDGET (services.config), sized for one 2-core, 24 GiB host: every campaign
# of the paper's evaluation (SPEC §14 preset) fits, the spec at the validation bounds
# does not (docs/DECISIONS.md, issue 10: cost model).
DEFAULT_BUDGETS = Budgets(cpu_seconds=172_800.0, stored_bytes=128 * _GIB, memory_bytes=4 * _GIB)


# --- the model file ------------------------------------------------------------------


@lru_cache(maxsize=None)
def load_model(path: str | None = None) -> dict:
    """Coefficients written by ``bench/calibrate_cost.py`` (cached per path)."""
    return json.loads(Path(path or MODEL_PATH).read_text())


# --- sizes from the spec --------------------------------------------------------------


def address_bits(spec) -> int:
    """``accelerator_options.address_bits`` of A3/A3_scaled (SPEC §4), default 8."""
    options = getattr(spec, "accelerator_options", None)
    if options is None:
        return DEFAULT_ADDRESS_BITS
    value = options.get("address_bits") if isinstance(options, dict) else getattr(options, "address_bits", None)
    return DEFAULT_ADDRESS_BITS if value is None else int(value)


def density_percents(spec) -> list[float]:
    """Target occupancy in percent of each density of the spec."""
    return [_PRESET_PERCENT[v] if isinstance(v, str) else float(v) for v in spec.environments.densities]


def robot_coefficients(robot: str, model: dict | None = None) -> tuple[dict, str]:
    """``(coefficients, "calibrated" | "fallback")`` of the voxel, box and node models."""
    model = model or load_model()
    robots = model["robots"]
    if robot in robots:
        return robots[robot], "calibrated"
    keys = robots[next(iter(robots))].keys()
    return {k: max(r[k] for r in robots.values()) for k in keys}, "fallback"


def voxels_per_motion(robot: str, grid: int, poses: int, motions: int, model: dict | None = None) -> float:
    """Mean swept voxels per motion ``v`` of a motion set (see the module docstring)."""
    c, _ = robot_coefficients(robot, model)
    x = (motions / float(poses) ** 2) ** (1.0 / c["dof"])
    g = float(grid)
    return max(1.0, g**3 * (c["a0"] + c["a1"] * x) + g**2 * (c["b0"] + c["b1"] * x) + c["c"] * g)


def _power(c: dict, name: str, v: float) -> float:
    return max(1.0, c[f"{name}_scale"] * v ** c[f"{name}_exp"])


def sizes(spec, model: dict | None = None) -> dict[str, float]:
    """Every size the CPU, memory and storage models use, from the spec alone."""
    model = model or load_model()
    ms, acc = spec.motion_set, spec.accelerator
    grid, motions = int(ms.grid), int(ms.motions)
    k = grid.bit_length() - 1
    c, _ = robot_coefficients(spec.robot, model)
    v = voxels_per_motion(spec.robot, grid, ms.poses, motions, model)
    a = address_bits(spec)
    if acc == "A1":
        words, word_bits, effect_sites = v, 3 * k, v * 3 * k
    elif acc == "A2":
        words = _power(c, "boxes", v)
        word_bits, effect_sites = 6 * k, words * 6 * k
    elif acc in ("A3", "A3_scaled"):
        words, word_bits = float(2**a), 16 + a
        effect_sites = min(float(2**a), _power(c, "nodes", v)) * word_bits
    else:
        words, word_bits, effect_sites = grid**3 / 64.0, 64, v
    E = int(spec.environments.count)
    percents = density_percents(spec)
    obstacle_per_env = [p / 100.0 * grid**3 for p in percents]
    rows = min(words * word_bits, effect_sites * model["row_share"][acc]) * motions
    return {
        "motions": motions, "poses": int(ms.poses), "grid": grid, "voxels_per_motion": v,
        "swept_voxels": v * motions, "words": words * motions, "word_bits": word_bits,
        "fault_sites": words * word_bits * motions, "rows": rows,
        "environments": E, "densities": len(percents), "env_count": E * len(percents),
        "obstacle_voxels": E * sum(obstacle_per_env), "obstacle_voxels_max": E * max(obstacle_per_env),
        # environment × motion pairs and environment-obstacle × swept-voxel hits (Phase 2 kernels)
        "env_motions": E * len(percents) * motions,
        "env_sweep": E * sum(obstacle_per_env) * v * motions / grid**3,
    }


def _leveugle(N: float, confidence: float, margin: float, p: float = 0.5) -> float:
    """Leveugle et al. 2009 sample size (as ``cefsim.analysis.sampling.leveugle_n``)."""
    if N <= 0:
        return 0.0
    t = _normal_quantile(confidence)
    return N / (1.0 + margin**2 * (N - 1.0) / (t**2 * p * (1.0 - p)))


@lru_cache(maxsize=64)
def _normal_quantile(confidence: float) -> float:
    """Two-sided normal quantile by bisection on ``erf`` (no SciPy in the API)."""
    target, lo, hi = 1.0 - (1.0 - confidence) / 2.0, 0.0, 40.0
    for _ in range(200):
        mid = (lo + hi) / 2.0
        lo, hi = (mid, hi) if 0.5 * (1.0 + math.erf(mid / math.sqrt(2.0))) < target else (lo, mid)
    return (lo + hi) / 2.0


def _pilot(N: float, spec) -> float:
    """Round-0 sample from a population ``N`` (Leveugle on the spec's margin)."""
    p = 0.5 if spec.expected_p is None else float(spec.expected_p)
    return float(min(N, math.ceil(_leveugle(N, spec.confidence, spec.error_margin, p))))


def _rounds_cap(pilot: float, population: float, spec) -> float:
    """Sample after the sequential rounds of a relative margin, at their cap."""
    if getattr(spec, "margin", "absolute") != "relative":
        return pilot
    rounds = int(getattr(spec, "max_rounds", DEFAULT_MAX_ROUNDS))
    return min(population, pilot * SEQUENTIAL_GROWTH ** max(rounds - 1, 0))


def _loglog(x: float, x0: float, y0: float, x1: float, y1: float) -> float:
    """``y`` at ``x`` on the line through ``(x0, y0)`` and ``(x1, y1)`` in log–log."""
    t = math.log(x / x0) / math.log(x1 / x0)
    return math.exp(math.log(y0) + t * math.log(y1 / y0))


def _growth_at(points, environments: float) -> float:
    """``[[environments, growth], …]`` (or one value) at ``environments``: log–log between
    the points, the nearest point's value outside."""
    if isinstance(points, int | float):
        return float(points)
    points = sorted((float(e), float(g)) for e, g in points)
    E = float(environments)
    if E <= points[0][0]:
        return points[0][1]
    for (e0, g0), (e1, g1) in zip(points, points[1:]):
        if E <= e1:
            return _loglog(E, e0, g0, e1, g1)
    return points[-1][1]


def rounds_growth(model: dict, mode: str, accelerator: str, environments: float, grid: int = 32) -> float | None:
    """Measured growth of a relative margin's sample over its round-0 pilot, at
    ``environments`` per density and ``grid``: ``rounds_growth[mode][accelerator]`` is one
    value, ``[[environments, growth], …]`` measured points (interpolated in log–log between
    them, the nearest point's value outside; A1: 51 at 300 environments, 6.6 at 10,000, the
    geometric mean of 4.1–16 over three robots), or such points per grid ``{"32": …,
    "64": …}``: log–log in the grid between measured grids, the smallest's below it. None
    if not measured, or above the largest grid measured (a smaller voxel makes P(SDC) of a
    bit smaller and the relative margin's rounds longer: jaco2 A4 at 10,000 environments
    grows 7.7× at G = 32 and ~1,000× at G = 64)."""
    entry = model.get("rounds_growth", {}).get(mode, {}).get(accelerator)
    if entry is None:
        return None
    if not isinstance(entry, dict):
        return _growth_at(entry, environments)
    grids = sorted((int(g), points) for g, points in entry.items())
    if grid <= grids[0][0]:
        return _growth_at(grids[0][1], environments)
    for (g0, p0), (g1, p1) in zip(grids, grids[1:]):
        if grid == g1:
            return _growth_at(p1, environments)
        if grid < g1:
            return _loglog(grid, g0, _growth_at(p0, environments), g1, _growth_at(p1, environments))
    return None


def _rounds_expected(pilot: float, cap: float, spec, model: dict, environments: float) -> float:
    """Sample the rounds of a relative margin are expected to end at: the pilot times the
    growth measured on paper-scale campaigns of this mode and accelerator
    (:func:`rounds_growth`, written by the benches), at most the cap; an accelerator or
    grid not measured is priced at the cap."""
    if getattr(spec, "margin", "absolute") != "relative":
        return pilot
    growth = rounds_growth(model, spec.mode, spec.accelerator, environments, int(spec.motion_set.grid))
    return cap if growth is None else min(cap, pilot * growth)


def _groups(model: dict, acc: str, rows: float) -> float:
    """Effective CEF groups ``a·rows^b`` (fitted: more rows, more groups big enough to
    take a full Leveugle sample)."""
    g = model["cef_groups"][acc]
    return float(g["scale"]) * max(rows, 1.0) ** float(g["exp"])


def phase2_runs(spec, s: dict, model: dict | None = None, *, bound: bool = False) -> tuple[float, float]:
    """``(modelled, round 0)`` Phase 2 (bit, environment) evaluations over all densities;
    a relative margin's rounds as expected (:func:`_rounds_expected`), or with ``bound``
    at their cap."""
    model = model or load_model()
    E, D, rows = s["environments"], s["densities"], s["rows"]
    rounds = _rounds_cap if bound else (lambda pilot, population, spec: _rounds_expected(
        pilot, _rounds_cap(pilot, population, spec), spec, model, E))
    if spec.mode == "exhaustive":
        return rows * E * D, rows * E * D
    if spec.mode == "uniform":
        population = s["fault_sites"] * E
        pilot = _pilot(population, spec)
        runs = rounds(pilot, population, spec)
    else:
        if spec.M is not None:  # every non-empty group gives min(N_h, M) bits
            H = model.get("cef_groups_nonempty", {}).get(spec.accelerator)
            H = max(1.0, min(_groups(model, spec.accelerator, rows) if H is None else H, rows))
            per_group = min(rows / H, float(spec.M))
        else:
            H = max(1.0, min(_groups(model, spec.accelerator, rows), rows))
            per_group = _pilot(rows / H, spec)
        pilot = H * per_group * E
        runs = rounds(pilot, rows * E, spec)
    cap = getattr(spec, "max_fi_runs", None)
    if cap is not None:  # a cap on the campaign's Phase-2 runs per density
        runs, pilot = min(runs, float(cap)), min(pilot, float(cap))
    return runs * D, pilot * D


# --- multi-cell upsets (SPEC §15) ---------------------------------------------------


def fault_shares(spec) -> dict[int, float]:
    """``{size: share}`` of the spec's fault model (``{1: 1.0}`` for single bit flips)."""
    fm = getattr(spec, "fault_model", None)
    if fm is None or getattr(fm, "kind", "single") != "mcu":
        return {1: 1.0}
    return {int(k): float(v) for k, v in fm.shares().items()}


def interleave_of(spec) -> int:
    fm = getattr(spec, "fault_model", None)
    return int(getattr(fm, "interleave", 1) or 1)


def event_sites(spec, s: dict) -> float:
    """Event sites of an mcu spec (SPEC §15 layout, as ``cefsim.events.event_counts``
    enumerates them): a full row of ``I`` words has ``B·I − k + 1`` starts of size ``k``,
    so per size ``fault_sites · (1 − (k−1)/(B·I))``; short last rows (``W mod I`` words,
    A1/A2) are counted as full ones (an upper bound: at most ``I − 1`` words a motion)."""
    B, I = float(s["word_bits"]), float(interleave_of(spec))
    return sum(s["fault_sites"] * max(0.0, 1.0 - (k - 1) / (B * I)) for k in fault_shares(spec))


def _by_interleave(table: dict, acc: str, interleave: int) -> tuple[float, bool]:
    """A calibrated per-accelerator, per-interleave value: the measured interleave at or
    below ``interleave`` closest to it (the largest measured one above all); an
    accelerator not measured takes the largest measured value (``False``: fallback)."""
    def pick(per_i: dict) -> float:
        keys = sorted(int(k) for k in per_i)
        below = [k for k in keys if k <= interleave]
        return float(per_i[str(below[-1] if below else keys[0])])

    measured = {a: v for a, v in table.items() if not a.startswith("_")}
    if acc in measured:
        return pick(measured[acc]), True
    return max(pick(v) for v in measured.values()), False


def _mcu_target(spec, rows: float) -> float:
    """Rows of one size ≥ 2 measured by event Phase 2 (``cefsim.mcu._target``: all for
    exhaustive, else ``M`` or Leveugle's n with the margin read as absolute)."""
    if rows <= 0 or spec.mode == "exhaustive":
        return max(rows, 0.0)
    if spec.M is not None:
        return min(rows, float(spec.M))
    p = 0.5 if spec.expected_p is None else float(spec.expected_p)
    return float(min(rows, math.ceil(_leveugle(rows, spec.confidence, spec.error_margin, p))))


def mcu_sizes(spec, s: dict, model: dict) -> dict[str, float]:
    """Event sites, event rows and event Phase 2 runs of an mcu spec (zeros for single).

    Rows (events with an effect) per event site are the single-bit Phase-1 rows per fault
    site times the measured ratio (``mcu.row_ratio``; at most every event); SEC-DED rows
    exist only for a size ``k ≥ 2I + 1`` (a word taking ≥ 3 of its cells) and are taken
    as many as the unprotected ones (an upper bound)."""
    if getattr(getattr(spec, "fault_model", None), "kind", "single") != "mcu":
        return {"event_sites": 0.0, "event_rows": 0.0, "mcu_fi_runs": 0.0, "calibrated": True}
    mcu = model["mcu"]
    I = interleave_of(spec)
    ratio, ok = _by_interleave(mcu["row_ratio"], spec.accelerator, I)
    share = min(1.0, ratio * s["rows"] / max(s["fault_sites"], 1.0))
    runs = 0.0
    B = float(s["word_bits"])
    for k in fault_shares(spec):
        if k == 1:  # size 1 is the single bits: its P(SDC | 1) comes from the single-bit Phase 2
            continue
        sites_k = s["fault_sites"] * max(0.0, 1.0 - (k - 1) / (B * I))
        target = _mcu_target(spec, sites_k * share)
        runs += target * (2.0 if k >= 2 * I + 1 else 1.0)
    sites = event_sites(spec, s)
    return {"event_sites": sites, "event_rows": sites * share, "mcu_fi_runs": runs * s["environments"] * s["densities"],
            "calibrated": ok}


def _mcu_cpu(spec, s: dict, m: dict, single_phase1: float, model: dict) -> dict[str, float]:
    """CPU of what an mcu campaign adds: event Phase 1 (the single-bit Phase 1 per fault
    site times the measured per-event ratio, per event site) and, when a size can put
    ≥ 3 cells in a word (``k > 2I``), the SEC-DED residual Phase 1 likewise; event Phase 2
    (measured CPU per event × environment run) and the report's passes over the event
    rows (word scores per density, the bits export's ``bit_cef`` once), times what the
    whole report and bundle steps of a campaign take over those passes
    (``mcu.report_campaign_factor``)."""
    mcu, acc, I = model["mcu"], spec.accelerator, interleave_of(spec)
    ratio, _ = _by_interleave(mcu["phase1_ratio"], acc, I)
    if max(fault_shares(spec)) > 2 * I:
        ratio += _by_interleave(mcu["secded_ratio"], acc, I)[0]
    per_run, _ = _by_interleave(mcu["phase2_per_run"], acc, I)
    scores, _ = _by_interleave(mcu["report_per_row"]["word_scores"], acc, I)
    bits, _ = _by_interleave(mcu["report_per_row"]["bit_cef"], acc, I)
    # the campaign's report and bundle steps over what the two passes alone take (measured)
    factor, _ = _by_interleave(mcu["report_campaign_factor"], acc, I)
    return {
        "mcu_phase1": single_phase1 * ratio * m["event_sites"] / max(s["fault_sites"], 1.0),
        "mcu_phase2": per_run * m["mcu_fi_runs"],
        "mcu_report": m["event_rows"] * (scores * s["densities"] + bits) * factor,
    }


# --- the estimate -------------------------------------------------------------------


def _linear(coef: dict, s: dict) -> float:
    return sum(value * (1.0 if name == "const" else s[name]) for name, value in coef.items())


def _per_robot(table: dict, robot: str) -> dict:
    """A robot's coefficients; an uncalibrated robot takes the largest of each."""
    if robot in table:
        return table[robot]
    return {k: max(c.get(k, 0.0) for c in table.values()) for k in set().union(*table.values())}


# Phase 2 of these accelerators picks, per motion chunk, an environment pass (cost ∝
# obstacle voxels × swept voxels) or environment bitsets (∝ sampled bits × |S_m| × E / 64)
# by the bits per motion (cefsim.analysis.phase2.prefer_env_bitsets); octree and A1
# exhaustive runs have kernels of their own.
BITSET_ACCELERATORS = ("A1", "A2", "A4")
BITSET_BITS_PER_PERCENT = 2.56  # bitsets while bits per motion < 256 × density fraction


def bitset_regime(sites_per_density: float, motions: int, density_percents: list[float]) -> bool:
    """Whether a cef-aware Phase 2 takes the environment-bitset kernel (for a set of
    densities: whether it does at their mean)."""
    touched = max(1.0, min(float(motions), sites_per_density))
    mean_percent = sum(density_percents) / len(density_percents)
    return sites_per_density / touched < BITSET_BITS_PER_PERCENT * mean_percent


PAPER_GRID = 32  # the grid the CPU terms are fitted at; others take a measured factor


def phase2_grid_factor(model: dict, mode: str, accelerator: str, grid: int) -> float:
    """Measured / modelled cef-aware Phase-2 CPU at ``grid`` (``phase2_grid[acc]``:
    ``{"64": factor}``, written by ``bench/calibrate_cost.py --rescale-phase2``): 1 at and
    below :data:`PAPER_GRID`, log–log between measured grids, the largest's above it.
    The terms are linear in the work; at G = 64 the per-cube and per-voxel environment
    tables (8× G = 32's) no longer fit in cache, and A3's Phase 2 costs ~9× its terms."""
    points = model.get("phase2_grid", {}).get(accelerator) if mode == "cef-aware" else None
    if not points or grid <= PAPER_GRID:
        return 1.0
    known = [(PAPER_GRID, 1.0)] + sorted((int(g), float(f)) for g, f in points.items())
    for (g0, f0), (g1, f1) in zip(known, known[1:]):
        if grid <= g1:
            return _loglog(grid, g0, f0, g1, f1)
    return known[-1][1]


def _phase2_cpu(spec, s: dict, model: dict) -> float:
    return _phase2_terms_cpu(spec, s, model) * phase2_grid_factor(
        model, spec.mode, spec.accelerator, int(spec.motion_set.grid))


def _phase2_terms_cpu(spec, s: dict, model: dict) -> float:
    acc, mode, cpu = spec.accelerator, spec.mode, model["cpu"]
    pass_coef = cpu["phase2"][f"{acc}/{mode}"]
    if not (mode == "cef-aware" and acc in cpu.get("phase2_bitsets", {})):
        return _linear(pass_coef, s)
    # each density picks its kernel: split the step's sizes by density
    percents = density_percents(spec)
    D, total = len(percents), sum(percents)
    out = 0.0
    for p in percents:
        part = {k: v / D for k, v in s.items() if isinstance(v, float | int)}
        part["env_sweep"] = s["env_sweep"] * p / total
        part["obstacle_voxels"] = s["obstacle_voxels"] * p / total
        bitsets = bitset_regime(s["plan_sites"] / D, s["motions"], [p])
        coef = cpu["phase2_bitsets"][acc] if bitsets else pass_coef
        out += _linear(coef, part) - coef.get("const", 0.0) * (1.0 - 1.0 / D)
    return out


def _cpu_by_step(spec, s: dict, model: dict) -> dict[str, float]:
    cpu = model["cpu"]
    acc, mode = spec.accelerator, spec.mode
    return {
        "motion_set": _linear(_per_robot(cpu["motion_set"], spec.robot), s),
        "environments": _linear(cpu["environments"], s),
        "image": _linear(cpu["image"][acc], s),
        "phase1": _linear(cpu["phase1"][acc], s),
        "plan": _linear(cpu["plan"][mode], s),
        "phase2": _phase2_cpu(spec, s, model),
        "report": _linear(cpu["report"][mode], s),
        "bundle": _linear(cpu["bundle"], s),
    }


_DRIVER = {  # which size drives each step's CPU time
    "motion_set": "swept_voxels", "environments": "environments", "image": "fault_sites",
    "phase1": "fault_sites", "plan": "phase1_rows", "phase2": "fi_runs",
    "report": "phase1_rows", "bundle": "phase1_rows",
    "mcu_phase1": "event_sites", "mcu_phase2": "mcu_fi_runs", "mcu_report": "event_rows",
}


_PART_NAMES = {"rows": "phase1_rows", "plan_sites": "phase2_sites"}  # model item → the name users see


def _parts(coef: dict, items: dict) -> tuple[tuple[str, int], ...]:
    return tuple((_PART_NAMES.get(k, k), int(max(0.0, v * items[k]))) for k, v in coef.items() if k in items)


def _resident(s: dict, share: float, envs_share: float, plan_sites: float) -> dict[str, float]:
    return {
        "swept_voxels": s["swept_voxels"] * share, "obstacle_voxels": s["obstacle_voxels"] * envs_share,
        "words": s["words"] * share, "rows": s["rows"] * share, "plan_sites": plan_sites * share,
    }


def _block_rows(rows: float, s: dict) -> float:
    """Of ``rows`` spread evenly over the fault sites, those of one report block."""
    return min(rows, rows / max(s["fault_sites"], 1.0) * REPORT_BLOCK_SITES)


def _sharded_steps(s: dict, share: float, envs_share: float, plan_sites: float, mode: str) -> dict[str, dict[str, float]]:
    """Items resident in the three heaviest processes of the sharded data path (SPEC §13):
    a Phase 1/2 shard (the whole motion set and image, the shard's swept voxels and
    Phase-1 rows, one density's environments, the plan's sites), a report step (motion
    set, per-word arrays — image, access counts, orderings, per-structure sums, the SIL
    plans' sort —, one report block's rows) and the bundle (motion set, image, the bits
    export's working set for one report block). The peak is the largest of them. An
    exhaustive plan lists no sites: its shards measure their own Phase-1 rows."""
    block_rows = _block_rows(s["rows"], s)
    # a worker keeps a Phase 1 that fits its part cache, whatever step it runs
    cached = s["rows"] * ROW_BYTES if s["rows"] * ROW_BYTES <= PART_CACHE_BYTES else 0.0
    return {
        "shard": {"motion_set_voxels": s["swept_voxels"], "image_words": s["words"],
                  "swept_voxels": s["swept_voxels"] * share, "rows": s["rows"] * share,
                  "obstacle_voxels": s["obstacle_voxels"] * envs_share,
                  # the kernels' per-site working set of the shard's own sites (the plan's
                  # site list itself is 16 B/site; exhaustive plans list none)
                  "plan_sites": 0.0 if mode == "exhaustive" else plan_sites * share, "part_cache_bytes": cached},
        # per word: its sums and orders; per word with a Phase-1 row (at most the rows),
        # the plans' sort of its score (A1: every word; A4 at G = 64: a fifth)
        "report": {"motion_set_voxels": s["swept_voxels"], "words": s["words"],
                   "scored_words": min(s["words"], s["rows"]), "rows": block_rows,
                   "part_cache_bytes": cached, "kept_model_bytes": min(s["rows"] * ROW_BYTES, SPILL_MEMORY_BYTES)},
        # finalize writes the bits export one report block at a time (numpy columns, the
        # Arrow tables of the pending row groups and their concatenation)
        "bundle": {"motion_set_voxels": s["swept_voxels"], "image_words": s["words"], "bits_rows": block_rows,
                   "part_cache_bytes": cached},
    }


def _mcu_step_parts(s: dict, m: dict, share: float, per_row: float, coef: dict) -> dict[str, tuple[tuple[str, int], ...]]:
    """Bytes an mcu campaign adds to the steps of :func:`_sharded_steps`: an event Phase 1
    shard its event rows (``per_row`` each); the report step a base, its per-word event
    arrays (the event model's word FIT and SEC-DED FIT, the word scores, the heuristics'
    orders and the plans' sorts) and a little per event row; the bundle the bits export's
    ``bit_cef`` over one report block's event rows (``mcu.report_peak``, measured)."""
    block_rows = _block_rows(m["event_rows"], s)
    return {
        "shard": (("event_rows", int(m["event_rows"] * share * per_row)),),
        "report": (("event_report_base", int(coef["bytes_fixed"])),
                   ("event_words", int(s["words"] * coef["bytes_per_word"])),
                   ("event_rows_report", int(m["event_rows"] * coef["bytes_per_event_row"]))),
        "bundle": (("event_block_rows", int(block_rows * coef["bytes_per_block_event_row"])),),
    }  # fmt: skip


def shard_count(motions: int, shard_motions: int = SHARD_MOTIONS, max_shards: int = MAX_SHARDS) -> int:
    """Shards per phase, as ``services.config.Settings.shard_count``."""
    return max(1, min(max_shards, -(-motions // shard_motions)))


# The layout the campaign steps run in: the sharded data path (cefsim.phase1.Phase1Parts,
# report blocks), in process and on the workers alike. "whole" is the former layout
# (every row in one process), kept to say what the data path saves.
RUNNING_LAYOUT = "sharded"
# Fault sites per report block (cefsim.phase1.REPORT_BLOCK_SITES; a test checks they agree).
REPORT_BLOCK_SITES = 1 << 22


def _with_runs(s: dict, fi: float, mode: str) -> dict:
    """Sizes ``s`` with the Phase-2 runs ``fi`` and what follows from them."""
    plan_sites = fi / s["environments"] if mode != "uniform" else fi
    return {**s, "fi_runs": fi, "plan_sites": plan_sites, "bitset_work": fi * s["voxels_per_motion"] / 64.0}


def estimate(
    spec,
    *,
    layout: str = RUNNING_LAYOUT,
    shard_motions: int = SHARD_MOTIONS,
    max_shards: int = MAX_SHARDS,
    model: dict | None = None,
) -> CostEstimate:
    """Predict a campaign's cost from its :class:`~cefsim.spec.CampaignSpec` alone.

    ``layout``: ``"sharded"`` (peak of the busiest process of the sharded data path;
    SPEC §13; how the steps run) or ``"whole"`` (every row in one process, the former layout).
    """
    if layout not in ("sharded", "whole"):
        raise ParameterError("layout", f"{layout!r} is unknown", "sharded | whole")
    model = model or load_model()
    s = sizes(spec, model)
    fi_max, _ = phase2_runs(spec, s, model, bound=True)
    cpu_max = sum(_cpu_by_step(spec, _with_runs(s, fi_max, spec.mode), model).values())
    fi, fi_pilot = phase2_runs(spec, s, model)
    s = _with_runs(s, fi, spec.mode)
    plan_sites = s["plan_sites"]
    cpu = _cpu_by_step(spec, s, model)
    m = mcu_sizes(spec, s, model)
    if m["event_sites"]:
        extra = _mcu_cpu(spec, s, m, cpu["phase1"], model)
        cpu.update(extra)
        cpu_max += sum(extra.values())
    steps = sorted(cpu, key=cpu.get)
    dominant = _DRIVER[steps[-1]]

    mem = model["memory"]
    whole_parts = _parts(mem["per_item"], _resident(s, 1.0, 1.0, plan_sites))
    n_shards = shard_count(s["motions"], shard_motions, max_shards)
    share = min(1.0, SHARD_SKEW / n_shards)
    one_density = s["obstacle_voxels_max"] / max(s["obstacle_voxels"], 1.0)
    step_parts = {name: _parts(mem["per_item_sharded"], items)
                  for name, items in _sharded_steps(s, share, one_density, plan_sites, spec.mode).items()}
    if m["event_sites"]:  # what the event rows add to each step, and to one process
        per_row, _ = _by_interleave(model["mcu"]["peak_bytes_per_row"], spec.accelerator, interleave_of(spec))
        added = _mcu_step_parts(s, m, share, per_row, model["mcu"]["report_peak"])
        for name, parts in added.items():
            step_parts[name] += parts
        whole_parts += (("event_rows", int(m["event_rows"] * per_row)),) + added["report"]
    shard_parts = max(step_parts.values(), key=lambda parts: sum(v for _, v in parts))
    peak_parts = shard_parts if layout == "sharded" else whole_parts
    peak = mem["base"] + sum(v for _, v in peak_parts)
    stored_parts = _parts(model["stored"], s)
    if m["event_sites"]:  # event parts (16 B a row) and events-<A>.parquet, as Phase-1 rows
        stored_parts = stored_parts + (("event_rows", int(m["event_rows"] * 2 * model["stored"]["rows"])),)
    _, voxel_model = robot_coefficients(spec.robot, model)
    return CostEstimate(
        fault_sites=int(round(s["fault_sites"])),
        phase1_rows=int(round(s["rows"])),
        fi_runs=int(round(fi)),
        cpu_seconds=float(sum(cpu.values())),
        peak_bytes=int(peak),
        stored_bytes=int(sum(v for _, v in stored_parts)),
        dominant=dominant,
        swept_voxels=int(round(s["swept_voxels"])),
        fi_runs_phase1=int(round(s["fault_sites"])),
        fi_runs_round0=int(round(fi_pilot)),
        fi_runs_max=int(round(fi_max)),
        cpu_seconds_max=float(cpu_max),
        peak_layout=layout,
        peak_bytes_whole=int(mem["base"] + sum(v for _, v in whole_parts)),
        voxel_model=voxel_model,
        event_sites=int(round(m["event_sites"])),
        event_rows=int(round(m["event_rows"])),
        mcu_fi_runs=int(round(m["mcu_fi_runs"])),
        mcu_model="" if not m["event_sites"] else ("calibrated" if m["calibrated"] else "fallback"),
        cpu_by_step=tuple((k, float(v)) for k, v in cpu.items()),
        stored_by_part=stored_parts,
        peak_by_part=(("process_base", int(mem["base"])),) + peak_parts,
    )


# --- admission ----------------------------------------------------------------------


def _human(value: float, unit: str) -> str:
    if unit == "bytes":
        return f"{value / _GIB:,.2f} GiB"
    if value >= 3600:
        return f"{value:,.0f} s ({value / 3600:,.1f} CPU hours)"
    return f"{value:,.1f} s"


_FACTORS = (  # (estimate field, budget field, unit, setting, what)
    ("cpu_seconds", "cpu_seconds", "s", "CEF_MAX_CPU_SECONDS", "CPU time"),
    ("stored_bytes", "stored_bytes", "bytes", "CEF_MAX_STORED_BYTES", "stored data"),
    ("peak_bytes", "memory_bytes", "bytes", "CEF_MEMORY_BUDGET", "memory per process"),
)


def admit(est: CostEstimate, budgets: Budgets) -> None:
    """Refuse a campaign over budget: :class:`ParameterError` naming the factor most over
    its budget (``field``), its estimate and the budget (``message``, ``allowed``)."""
    over = []
    for name, budget_name, unit, setting, what in _FACTORS:
        value, budget = float(getattr(est, name)), float(getattr(budgets, budget_name))
        if value > budget:
            over.append((value / budget, name, value, budget, unit, setting, what))
    if not over:
        return
    _, name, value, budget, unit, setting, what = max(over)
    raise ParameterError(
        name,
        f"predicted {what} {_human(value, unit)} exceeds the budget of {_human(budget, unit)}; {_driver(est, name)}",
        f"{name} at most {_human(budget, unit)} ({setting}); fewer motions, poses, environments, "
        f"densities, a smaller grid or a sampling mode",
    )


def _driver(est: CostEstimate, factor: str) -> str:
    """"dominant factor X (its size)" for the exceeded budget: the CPU step's driver, or
    the item taking most of the stored or peak bytes."""
    if factor == "cpu_seconds":
        amount = getattr(est, est.dominant, None)
        return f"dominant factor {est.dominant}" + (f" ({amount:,})" if isinstance(amount, int) else "")
    parts = dict(est.stored_by_part if factor == "stored_bytes" else est.peak_by_part)
    top = max(parts, key=parts.get)
    return f"dominant factor {top} ({_human(parts[top], 'bytes')})"


def verdict(est: CostEstimate, budgets: Budgets) -> dict[str, Any]:
    """``{"admitted": bool, "error": {field, message, allowed} | None, "budgets": ...}``."""
    try:
        admit(est, budgets)
        error = None
    except ParameterError as exc:
        error = {"field": exc.field, "message": exc.message, "allowed": exc.allowed}
    return {"admitted": error is None, "error": error, "budgets": asdict(budgets)}
