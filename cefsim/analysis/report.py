"""report.json (SPEC §11) and the self-contained report.html.

The report holds no wall-clock times, hostnames or paths: the same spec gives the same
bytes in process and through the service. Numbers are plain ``int``/``float``; values
that do not exist (an infinite FIT reduction, an unsampled group) are ``None``.
"""

from __future__ import annotations

import html
import io
import json
import math
from collections.abc import Mapping

import numpy as np

from .fit import SIL_BOUNDS
from .mitigation import (
    HEURISTICS,
    DiskArrays,
    ModelSpill,
    StreamedProfile,
    WordSums,
    bit_probabilities,
    curve_budgets,
    fit_per_probability,
    fit_reduction_curve,
    make_ordering,
    plan_summaries,
    placement_map,
    structure_extra,
    WORD_SUM_COLUMNS,
)
from ..errors import require
from .phase2 import as_counts_parts, estimate, group_estimates, tally
from ..accelerators import accelerator_of
from ..accelerators.access import cef_share_counts, environment_access_counts, merge_share_counts
from ..phase1 import as_parts, report_blocks
from .compare import compare_curves, geometric_mean
from .phase2 import round_config


def plain(value):
    """Recursively convert numpy scalars/arrays to JSON types; NaN and ±inf → ``None``."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [plain(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def cef_distribution(phase1) -> dict:
    """CEF distribution of all fault sites: groups and the paper's §6.1.3 statistics."""
    cef, bits = (np.asarray(a, dtype=np.int64) for a in phase1.cef_groups())
    total = max(int(bits.sum()), 1)
    cdf = np.cumsum(bits) / total
    quantile = lambda q: int(cef[min(int(np.searchsorted(cdf, q)), cef.size - 1)]) if cef.size else 0
    return {
        "cef": cef.tolist(),
        "bits": bits.tolist(),
        "fraction_cef_0": float(bits[cef == 0].sum() / total),
        "fraction_cef_gt_6": float(bits[cef > 6].sum() / total),
        "fraction_cef_gt_10": float(bits[cef > 10].sum() / total),
        "mean": float(np.dot(cef, bits) / total),
        "max": int(cef.max()) if cef.size else 0,
        "median": quantile(0.5),
        "p90": quantile(0.9),
        "p99": quantile(0.99),
    }


def applicable_heuristics(accelerator: str) -> tuple[str, ...]:
    """SPEC §8 heuristics that apply (``box_volume`` is A2 only)."""
    return tuple(h for h in HEURISTICS if h != "box_volume" or accelerator == "A2")


def mitigation_section(models, orderings, *, image, scale, accelerator, storage_share, plan_factor: float = 1.0) -> dict:
    """Curves of every heuristic and SIL 1–4 plans for one density's per-bit model.

    ``models()`` yields the model's :class:`BitProbabilities` range by range; it is called
    once, and its models are kept (:class:`ModelSpill`) for the curves' pass. ``orderings``
    maps a heuristic to its ordering as the curves need it (``make_ordering(..., curve=True)``), to a
    function building one (called after the models' pass, one at a time), or — ``ideal`` —
    to a function of the per-structure FIT sums (its scores); the section takes the orders
    and empties ``orderings``, so they are freed once the curves are built. ``ideal`` is
    built first: the per-structure sums then wait on local disk (:class:`DiskArrays`, 8 B
    per structure) through the other orders and the curves' pass, until the plans."""
    n_words, wb = int(image.indptr[-1]), int(image.word_bits)
    spill, disk = ModelSpill(), DiskArrays()
    try:
        per_structure = structure_extra(spill.keep(models()), n_words, wb)  # ideal's scores: FIT / scale
        given, names = dict(orderings), list(orderings)
        orderings.clear()
        built = {"ideal": given.pop("ideal")(per_structure)} if callable(given.get("ideal")) else {}
        disk.put("per_structure", per_structure)
        del per_structure
        for name in list(given):
            o = given.pop(name)
            built[name] = o() if callable(o) else o
        orderings = {name: built.pop(name) for name in names}  # in the heuristics' order
        profiles = None
        for model in spill:
            if profiles is None:
                profiles = {name: StreamedProfile(o, curve_budgets(o), scale, model.base, o.n_words * o.word_bits)
                            for name, o in orderings.items()}
            for profile in profiles.values():
                profile.add(model)
        spill.close()
        curves = {name: fit_reduction_curve(profiles[name], ordering) for name, ordering in orderings.items()}
        del profiles, orderings  # the orders' per-structure arrays go before the plans' sort
        per_structure = disk.pop("per_structure")
    finally:
        spill.close()
        disk.close()
    per_structure *= scale
    if plan_factor != 1.0:  # plans judged on the FIT that ``sil`` is judged on (SPEC §8)
        per_structure *= plan_factor  # in place: a per-word float array less
    plans = plan_summaries(per_structure, accelerator=accelerator, word_bits=wb, storage_share=storage_share)
    return {"curves": curves, "plans": plans}


def density_models(plan, phase1, counts, image, groups, totals, sums: dict | None = None):
    """A function yielding one density's per-bit models over :func:`report_blocks` (one
    pass per call; each block's Phase-1 rows and counts read from their parts).
    ``sums`` (:class:`~cefsim.analysis.mitigation.WordSums`): filled from the same rows
    during a pass, so the ``cef``/``cs_volume`` orders need no pass of their own."""

    parts, counts = as_parts(phase1, image), as_counts_parts(counts, plan.fault_sites)
    blocks = report_blocks(image)
    wb = int(image.word_bits)

    def models():
        for lo, hi in blocks:
            rows = parts.rows_between(lo, hi)
            if sums is not None:
                sums.add(rows, lo, hi)
            yield bit_probabilities(plan, rows, counts.rows_between(lo, hi), groups, totals)

    return models


def fit_scale(spec, image, phase1) -> tuple[int, int, float, float]:
    """``(bits_cdm, reuse_n, fit_raw, FIT per unit of mean P(SDC-C))`` of a campaign (Eq. 2)."""

    acc = accelerator_of(image)
    bits_cdm = int(acc.bits_cdm(image))
    reuse_n = int(spec.reuse_n if spec.reuse_n is not None else acc.reuse_n)
    fit_raw = float(spec.fit_raw)
    return bits_cdm, reuse_n, fit_raw, fit_per_probability(bits_cdm, int(phase1.fault_sites), fit_raw, reuse_n)


def heuristic_ordering(name: str, *, spec, image, phase1, access=None, model=None, curve: bool = False):
    """The seeded protection order of heuristic ``name`` (``model`` for ``ideal``,
    ``access`` for ``access_frequency``); ``curve``: as the curves need it."""

    if name == "ideal":
        return make_ordering("ideal", phase1=phase1, image=image, seed=spec.seed, ideal=model, curve=curve)
    fields = accelerator_of(image).fields(image.grid)
    return make_ordering(name, phase1=phase1, image=image, seed=spec.seed, fields=fields, access=access, curve=curve)


def density_placement(spec, image, phase1, plan, counts, heuristic: str, budget, access=None, envs=None) -> dict:
    """Placement map (SPEC §8) of one density's results, on the report's FIT scale and orderings."""
    allowed = applicable_heuristics(image.accelerator)
    require(heuristic in allowed, "heuristic", f"{heuristic!r} does not apply to {image.accelerator}", ", ".join(allowed))
    totals = tally(plan, phase1, counts, image)
    models = density_models(plan, phase1, counts, image, group_estimates(plan, totals=totals), totals)
    if heuristic == "ideal":
        scores = structure_extra(models(), int(image.indptr[-1]), int(image.word_bits))
        ordering = make_ordering("ideal", phase1=phase1, image=image, seed=spec.seed, scores=scores)
    else:
        if heuristic == "access_frequency" and envs is not None:
            access = density_access(image, envs)
        ordering = heuristic_ordering(heuristic, spec=spec, image=image, phase1=phase1, access=access)
    return placement_map(models(), ordering, image, fit_scale(spec, image, phase1)[3], budget)


def spec_round_config(spec, seed=0, label: str = ""):
    """The spec's Phase-2 round configuration (SPEC §6) for a density's sampling ``seed``."""

    return round_config(spec.mode, seed=seed, label=label, confidence=spec.confidence, error_margin=spec.error_margin,
                        margin=spec.margin, M=spec.M, expected_p=spec.expected_p, m_policy=spec.m_policy,
                        max_rounds=spec.max_rounds, max_fi_runs=spec.max_fi_runs)


def density_section(spec, image, phase1, plan, counts, density_percent: float, access, orderings=None,
                    rounds: int = 1, envs=None, totals=None) -> dict:
    """One density's entry of ``report.json["densities"]`` (JSON types): estimates, CEF
    groups, FIT and SIL, and the mitigation curves and plans. Densities are independent,
    so the service computes them in parallel; ``orderings`` (the non-ideal heuristics'
    orders, shared by all densities) are built here when not given. ``phase1`` and
    ``counts`` are merged results or parts (Phase1Parts, Phase2Parts): the bits are read
    once, block by block (the per-bit models, the per-structure sums and the
    ``cef``/``cs_volume`` scores in one pass; the curves from the models kept on local
    disk). ``totals``: the density's :func:`tally` if known (the service sums its
    shards' stored tallies, :func:`~cefsim.analysis.phase2.density_tally`), else read."""

    bits_cdm, reuse_n, fit_raw, scale = fit_scale(spec, image, phase1)
    if envs is not None:  # access frequency measured on this density's environments (SPEC §8)
        access = density_access(image, envs)
    sums = None
    if orderings is None:
        sums = WordSums(image)  # filled by the models' pass, kept on local disk until the orders
        orderings = density_independent_orderings(spec, image, phase1, access, sums=sums)
    elif envs is not None and "access_frequency" in applicable_heuristics(image.accelerator):
        measured = heuristic_ordering("access_frequency", spec=spec, image=image, phase1=phase1, access=access,
                                      curve=True)
        # in the heuristics' order, as density_independent_orderings builds them (report.html lists them so)
        orderings = {name: measured if name == "access_frequency" else orderings[name]
                     for name in applicable_heuristics(image.accelerator)
                     if name in orderings or name == "access_frequency"}
    del access  # reads per word (8 B/word): past its order, not needed while the curves are built
    if totals is None:
        totals = tally(plan, phase1, counts, image)
    sequential = None
    if plan.mode != "exhaustive":

        zero_rows = int(as_parts(phase1, image).summary.cef_rows[0])
        sequential = (spec_round_config(spec), int(rounds), zero_rows)
    entry = estimate(plan, None, None, bits_cdm=bits_cdm, fit_raw=fit_raw, reuse_n=reuse_n, totals=totals,
                     rounds=sequential)
    models = density_models(plan, phase1, counts, image, group_estimates(plan, totals=totals), totals, sums)
    ideal = lambda scores: make_ordering("ideal", phase1=phase1, image=image, seed=spec.seed, scores=scores, curve=True)
    entry["density_percent"] = float(density_percent)
    # Plans on the FIT ``sil`` is judged on, the interval's upper end (SPEC §8): every
    # structure's FIT scaled by FIT_high / FIT_estimate (1 for exhaustive, exact).
    fit = entry["fit"]
    plan_factor = 1.0
    if plan.mode != "exhaustive" and fit["estimate"] > 0:
        plan_factor = float(fit["ci_high"]) / float(fit["estimate"])
    section_orderings = {**orderings, "ideal": ideal}
    del orderings  # mitigation_section empties section_orderings: its orders are freed before the plans
    try:
        entry["mitigation"] = mitigation_section(
            models, section_orderings, image=image, scale=scale,
            accelerator=image.accelerator, storage_share=tuple(accelerator_of(image).storage_share),
            plan_factor=plan_factor,
        )
    finally:
        if sums is not None:
            sums.close()
    entry["mitigation"]["ideal_source"] = "exhaustive" if plan.mode == "exhaustive" else "estimated per-bit P(SDC-C)"
    if plan.mode != "exhaustive":
        entry["mitigation"]["plans_fit"] = (
            "upper end of the FIT interval, as sil (each structure's FIT times fit.ci_high / fit.estimate)")
        entry["mitigation"]["curves_source"] = (
            "CEF-group model: measured bits their own P(SDC-C), the others their group's estimate; "
            "the 'ideal' curve ranks on that model, not on exhaustive results")
    entry["mitigation"]["cef_over"] = cef_over_section(entry["mitigation"]["curves"])
    return plain(entry)


def cef_over_section(curves: Mapping[str, dict]) -> dict:
    """"cef over X" of one density (SPEC §8, paper §6.2): for every other curve X, the
    ratio of FIT reductions at the fixed protected fractions, the geometric mean over
    f = 0.01…0.99 with its count of finite points, and where each curve reaches FIT 0
    (:func:`cefsim.analysis.compare.compare_curves`). ``ideal`` is among the X (the paper's
    "lower FIT rate than ideal", < 1 where ideal does better)."""

    if "cef" not in curves:
        return {}
    return {name: compare_curves(curves["cef"], curve) for name, curve in curves.items() if name != "cef"}


def cef_over_summary(densities: Mapping[str, dict]) -> dict:
    """Campaign-level "cef over X": per X the geometric mean of the densities' means, as
    :func:`cefsim.analysis.compare.per_accelerator` pools one accelerator (the paper's
    per-accelerator figure; studies then pool across accelerators with
    :func:`~cefsim.analysis.compare.pool`), with the densities it used."""

    out: dict = {}
    names = []
    for d in densities.values():
        for name in d.get("mitigation", {}).get("cef_over", {}):
            if name not in names:
                names.append(name)
    for name in names:
        used = {label: d["mitigation"]["cef_over"][name]["mean"] for label, d in densities.items()
                if name in d.get("mitigation", {}).get("cef_over", {})}
        finite = [label for label, v in used.items() if v is not None]
        out[name] = {"mean": geometric_mean(used[label] for label in finite), "densities": finite,
                     "how": "geometric mean of the densities' means (one accelerator's figure, paper §6.2)"}
    return out


def density_access(image, envs):
    """Reads of every word over one collision query per environment of the density, its
    obstacle voxels as input (SPEC §8; :func:`~cefsim.accelerators.access.environment_access_counts`)."""

    return environment_access_counts(image, envs)


def density_independent_orderings(spec, image, phase1, access, sums=None) -> dict:
    """Protection orders of every applicable heuristic but ``ideal`` (which needs a density's
    model) and — without ``access`` — ``access_frequency`` (each density measures its own);
    each as the curves need it (``make_ordering(..., curve=True)``), built one at a time, or a function
    building it when :func:`mitigation_section` needs it: ``bit_position`` (its ranks are
    4 B/word), and with ``sums`` (:class:`~cefsim.analysis.mitigation.WordSums`, filled by
    a density's models pass) the ``cef`` and ``cs_volume`` orders, from the sums after that
    pass instead of a pass of their own."""

    def order(name: str):
        if sums is not None and name in WORD_SUM_COLUMNS:
            return lambda: make_ordering(name, phase1=phase1, image=image, seed=spec.seed, scores=sums.pop(name),
                                         curve=True)
        if name == "bit_position":  # its ranks are 4 B/word: built when the curves are
            return lambda: heuristic_ordering(name, spec=spec, image=image, phase1=phase1)
        return heuristic_ordering(name, spec=spec, image=image, phase1=phase1, access=access, curve=True)

    return {
        name: order(name)
        for name in applicable_heuristics(image.accelerator)
        if name != "ideal" and (name != "access_frequency" or access is not None)
    }


def assemble_report(spec, motion_set, image, phase1, densities: dict) -> dict:
    """report.json content (SPEC §11) around per-density sections from :func:`density_section`
    (``densities`` keyed by label, in the spec's order)."""
    bits_cdm, reuse_n, fit_raw, _ = fit_scale(spec, image, phase1)
    return plain({
        "spec": spec.canonical(),
        "accelerator": image.accelerator,
        "bits_cdm": bits_cdm,
        "fault_sites": int(phase1.fault_sites),
        "word_bits": int(image.word_bits),
        "structures": int(image.indptr[-1]),
        "motions": int(motion_set.n_motions),
        "reuse_n": reuse_n,
        "fit_raw": fit_raw,
        "cef_distribution": {**cef_distribution(phase1), **octree_shares(image, phase1)},
        "densities": densities,
        "cef_over": cef_over_summary(densities),
    })


def octree_shares(image, phase1) -> dict:
    """A3/A3_scaled (SPEC §8): CEF shares over all ``2^a`` entries and over the entries in
    use (reached by the fault-free tree), summed Phase-1 part by part; ``{}`` otherwise."""
    if image.accelerator not in ("A3", "A3_scaled"):
        return {}

    merged = merge_share_counts([cef_share_counts(part, image) for part in as_parts(phase1, image)])
    return {"entry_shares": merged}


def build_report(spec, motion_set, envs_by_label, image, phase1, plans, counts, access, rounds=None) -> dict:
    """report.json content (SPEC §11), all densities in one call.

    Parameters
    ----------
    spec : CampaignSpec
        ``canonical()`` goes to ``spec``; ``fit_raw``, ``reuse_n`` and ``seed`` are used.
    motion_set : MotionSet
    envs_by_label : dict[str, EnvironmentSet]
    image : Image
    phase1 : Phase1Result
    plans, counts : dict[str, Phase2Plan], dict[str, Phase2Counts]
        Keyed by density label, as ``envs_by_label``.
    access : int64 (n_words,) or None
        Reads per word per collision query (``access_counts``); unused when each density's
        environments are given (access frequency is measured on them), so ``None`` then.
    rounds : dict[str, int], optional
        Phase-2 rounds measured per density (default 1); ``plans`` hold round 0 and
        ``counts`` the counts of every round.
    """
    orderings = density_independent_orderings(spec, image, phase1, access)
    rounds = rounds or {}
    densities = {
        label: density_section(spec, image, phase1, plans[label], counts[label], envs.density_percent, access, orderings,
                               rounds=rounds.get(label, 1), envs=envs)
        for label, envs in envs_by_label.items()
    }
    return assemble_report(spec, motion_set, image, phase1, densities)


def _svg(fig) -> str:
    # Fixed margins (see the figures) rather than bbox_inches="tight", which draws every
    # figure twice: the report's six plots render in 1.4 s instead of 2.1 s.
    buf = io.StringIO()
    fig.savefig(buf, format="svg", metadata={"Date": None})
    text = buf.getvalue()
    return text[text.index("<svg"):]


def _pyplot():
    import matplotlib  # deferred: heavy, only the figures need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams["svg.hashsalt"] = "cefsim-report"
    return plt


def _label_axes(ax, xlabel: str, ylabel: str, title: str, *, log_y: bool = False, legend: bool = True) -> None:
    if log_y:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if legend:
        ax.legend(fontsize=7)
    ax.grid(alpha=0.3)


def density_figure(label: str, entry: dict) -> str:
    """SVG of one density's selective-mitigation plots (FIT reduction curves; area vs
    FIT of the SIL plans) from its report section; a pure function of ``entry``."""
    plt = _pyplot()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 3.6))
    fig.subplots_adjust(left=0.08, right=0.99, bottom=0.14, top=0.92, wspace=0.22)
    for name, c in entry["mitigation"]["curves"].items():
        y = [r if r is not None else np.nan for r in c["reduction"]]
        ax.plot(c["fraction"], y, label=name)
    _label_axes(ax, "protected fraction of bits", "FIT reduction (×)", f"{label}: FIT reduction vs protected fraction",
                log_y=True)
    plans = entry["mitigation"]["plans"]
    bx.plot([p["area_overhead_percent"] for p in plans], [max(p["fit_after"], 1e-12) for p in plans], "o-", label="CEF-aware plan")
    for p in plans:
        bx.annotate(f"SIL {p['sil_target']}", (p["area_overhead_percent"], max(p["fit_after"], 1e-12)), fontsize=7)
    full = plans[0]["protect_all"]
    bx.plot([full["area_overhead_percent"]], [max(full["fit_after"], 1e-12)], "s", label=f"all {full['technique']}")
    for level, bound in SIL_BOUNDS.items():
        bx.axhline(bound, ls="--", lw=0.7, color="grey")
        bx.text(0, bound, f" SIL {level}", fontsize=7, va="bottom")
    bx.axhline(plans[0]["fit_before"], lw=0.7, color="red", label="unprotected")
    _label_axes(bx, "area overhead (% of CDM)", "FIT", f"{label}: area overhead vs FIT", log_y=True)
    try:
        return _svg(fig)
    finally:
        plt.close(fig)


def _figures(report: dict, density_figures) -> list[tuple[str, str]]:
    plt = _pyplot()
    out = []
    dist = report["cef_distribution"]
    fig, ax = plt.subplots(figsize=(5, 3.4))
    fig.subplots_adjust(left=0.15, right=0.97, bottom=0.14, top=0.92)
    total = max(sum(dist["bits"]), 1)
    ax.step(dist["cef"], np.cumsum(dist["bits"]) / total, where="post")
    _label_axes(ax, "CEF", "fraction of bits with CEF ≤ x", f"{report['accelerator']}: CEF distribution (CDF of bits)",
                legend=False)
    out.append(("CEF distribution of the bits (CDF)", _svg(fig)))  # the h2 "CEF distribution" is the statistics
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 3.4))
    fig.subplots_adjust(left=0.15, right=0.97, bottom=0.14, top=0.92)
    for label, d in report["densities"].items():
        rows = [g for g in d["cef_groups"] if g["p_sdc"] is not None]
        x = np.array([g["cef"] for g in rows], dtype=float)
        y = np.array([g["p_sdc"] for g in rows])
        err = np.array([[g["p_sdc"] - g["ci_low"], g["ci_high"] - g["p_sdc"]] for g in rows]).T.reshape(2, -1)
        ax.errorbar(x, y, yerr=err, fmt="o-", ms=3, capsize=2, label=f"{label} ({d['density_percent']:.2f} %)")
    _label_axes(ax, "CEF", "P(SDC-C)", f"SDC-C probability vs CEF ({report['spec'].get('confidence', 0.95):.0%} CI bars)")
    out.append(("SDC-C probability vs CEF", _svg(fig)))
    plt.close(fig)

    for label, d in report["densities"].items():
        svg = density_figures[label] if label in density_figures else density_figure(label, d)
        out.append((f"Selective mitigation, {label}", svg))
    return out


def _fmt(x, digits=4) -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return f"{x:,}" if isinstance(x, int) else html.escape(str(x))


def _ci(d: dict) -> str:
    """An interval cell: ``[ci_low, ci_high]`` of an estimate dict."""
    return f"[{_fmt(d['ci_low'])}, {_fmt(d['ci_high'])}]"


def mcu_html(report: dict) -> list[str]:
    """The SPEC §15 sections of an mcu campaign (nothing for single bit flips)."""
    dens = {label: d["mcu"] for label, d in report["densities"].items() if "mcu" in d}
    if not dens:
        return []
    first = next(iter(dens.values()))
    fm = first["fault_model"]
    out = ["<h2>Multi-cell upsets (SPEC §15)</h2>",
           "<p>Event sizes and shares: " + ", ".join(f"{k}: {_fmt(v)}" for k, v in fm["sizes"].items())
           + f" · interleave {fm['interleave']} · the headline P(SDC-C), FIT and SIL above are the MCU figures.</p>"]
    rows = ["<tr><th>density</th><th>size</th><th>share</th><th>event sites</th><th>rows with C≠∅</th><th>measured</th>"
            "<th>P(SDC | k)</th><th>CI</th><th>FIT (share of)</th></tr>"]
    for label, m in dens.items():
        for k, p in m["p_sdc_by_size"].items():
            f = m["fit_by_size"][k]
            rows.append(f"<tr><td>{html.escape(label)}</td><td>{k}</td><td>{_fmt(m['fault_model']['sizes'].get(k))}</td>"
                        f"<td>{_fmt(p['events'])}</td><td>{_fmt(p['rows'])}</td><td>{html.escape(p.get('source') or _fmt(p['measured']))}</td>"
                        f"<td>{_fmt(p['estimate'])}</td><td>{_ci(p)}</td>"
                        f"<td>{_fmt(f['estimate'])}</td></tr>")
    out += ["<h3>FIT by event size</h3>", "<table>" + "".join(rows) + "</table>"]
    rows = ["<tr><th>density</th><th>single-bit FIT</th><th>CI</th><th>SIL</th><th>MCU SDC FIT</th><th>CI</th><th>SIL</th>"
            "<th>DUE FIT (SEC-DED)</th></tr>"]
    for label, m in dens.items():
        s, f = m["single_bit"]["fit"], m["fit"]
        rows.append(f"<tr><td>{html.escape(label)}</td><td>{_fmt(s['estimate'])}</td><td>{_ci(s)}</td>"
                    f"<td>{m['single_bit']['sil']}</td><td>{_fmt(f['estimate'])}</td><td>{_ci(f)}</td>"
                    f"<td>{m['sil']}</td><td>{_fmt(m['due']['fit'])}</td></tr>")
    out += ["<h3>Single-bit vs MCU FIT, DUE FIT</h3>", "<table>" + "".join(rows) + "</table>"]
    rows = ["<tr><th>density</th><th>ECC</th><th>interleave</th><th>SDC FIT</th><th>CI</th><th>DUE FIT</th>"
            "<th>corrected / DUE / passes (events)</th></tr>"]
    for label, m in dens.items():
        for name, e in m["ecc"].items():
            if not isinstance(e, dict):
                continue
            tot = {o: sum(c[o] for c in e["outcomes"].values()) for o in ("corrected", "due", "passes")}
            f = e["sdc_fit"]
            rows.append(f"<tr><td>{html.escape(label)}</td><td>SEC-DED {html.escape(name.replace('_', ' '))}</td>"
                        f"<td>{e['interleave']}</td><td>{_fmt(f['estimate'])}</td><td>{_ci(f)}</td>"
                        f"<td>{_fmt(e['due_fit'])}</td><td>{_fmt(tot['corrected'])} / {_fmt(tot['due'])} / {_fmt(tot['passes'])}</td></tr>")
    out += ["<h3>SEC-DED with and without interleaving (every word protected)</h3>",
            f"<p>{first['ecc']['check_bits']} check bits per word.</p>", "<table>" + "".join(rows) + "</table>"]
    rows = ["<tr><th>density</th><th>SIL target</th><th>technique</th><th>feasible</th><th>FIT after</th><th>area %</th>"
            "<th>power %</th><th>structures</th></tr>"]
    for label, m in dens.items():
        for family, plans in m["mitigation"]["plans"].items():
            for p in plans:
                n = p["structures"] if isinstance(p["structures"], int) else sum(p["structures"].values())
                rows.append(f"<tr><td>{html.escape(label)}</td><td>{p['sil_target']}</td><td>{html.escape(p.get('technique', family))}</td>"
                            f"<td>{_fmt(p['feasible'])}</td><td>{_fmt(p['fit_after'])}</td><td>{_fmt(p['area_overhead_percent'])}</td>"
                            f"<td>{_fmt(p['power_overhead_percent'])}</td><td>{_fmt(n)}</td></tr>")
    out += ["<h3>Mitigation plans under the fault model (upper end of the MCU FIT)</h3>", "<table>" + "".join(rows) + "</table>"]
    return out


def _cef_over_html(report: dict) -> list[str]:
    """The "cef over X" table: per density and heuristic X the ratio of FIT reductions at
    the fixed fractions, the geometric mean with its points, the f where each curve
    reaches FIT 0; then the campaign's figure per X (geometric mean over densities)."""
    summary = report.get("cef_over")
    if not summary:
        return []
    fixed = None
    rows = []
    for label, d in report["densities"].items():
        for name, c in d.get("mitigation", {}).get("cef_over", {}).items():
            if fixed is None:
                fixed = list(c["at"])
            zero = c["zero_at"]
            rows.append(
                f"<tr><td>{html.escape(label)}</td><td>{html.escape(name)}</td>"
                + "".join(f"<td>{_fmt(c['at'][f])}</td>" for f in fixed)
                + f"<td>{_fmt(c['mean'])}</td><td>{c['points']} of {c['grid_points']}</td>"
                f"<td>{_fmt(zero['cef'])}</td><td>{_fmt(zero['other'])}</td></tr>")
    if not rows:
        return []
    head = ("<tr><th>density</th><th>X</th>" + "".join(f"<th>f = {html.escape(f)}</th>" for f in fixed)
            + "<th>geometric mean</th><th>points</th><th>cef at FIT 0 from f</th><th>X at FIT 0 from f</th></tr>")
    overall = " · ".join(f"{html.escape(name)} {_fmt(v['mean'])} ({len(v['densities'])} densities)"
                         for name, v in summary.items())
    return ["<h2>CEF over other heuristics (ratio of FIT reductions at the same protected fraction)</h2>",
            "<p>Mean: geometric mean of the finite ratios over f = 0.01…0.99; campaign figure (geometric "
            f"mean over densities): {overall}.</p>",
            "<table>" + head + "".join(rows) + "</table>"]


def render_html(report: dict, density_figures: Mapping[str, str] | None = None) -> str:
    """A self-contained HTML page (inline SVG plots, no external resources).

    ``density_figures`` maps a density label to its :func:`density_figure`, already
    rendered (the service draws them in parallel); missing ones are drawn here."""
    spec = report["spec"]
    head = [
        f"<h1>CEF campaign: {html.escape(str(spec.get('robot')))} / {html.escape(report['accelerator'])}, {html.escape(str(spec.get('mode')))}</h1>",
        "<p>bits<sub>CDM</sub> = {} · fault sites = {} · word = {} bits · N = {} · FIT<sub>raw</sub> = {} FIT/Mb · confidence {} · error margin {}</p>".format(
            _fmt(report["bits_cdm"]), _fmt(report["fault_sites"]), report["word_bits"], _fmt(report["reuse_n"]),
            _fmt(report["fit_raw"]), _fmt(spec.get("confidence")), _fmt(spec.get("error_margin")),
        ),
    ]
    rows = ["<tr><th>density</th><th>achieved %</th><th>P(SDC-C)</th><th>CI</th><th>FIT</th><th>FIT CI</th>"
            "<th>SIL (upper bound)</th><th>SIL (estimate)</th><th>FI runs</th><th>speedup</th></tr>"]
    for label, d in report["densities"].items():
        p, f = d["p_sdc"], d["fit"]
        rows.append(
            f"<tr><td>{html.escape(label)}</td><td>{_fmt(d['density_percent'])}</td><td>{_fmt(p['estimate'])}</td>"
            f"<td>{_ci(p)}</td><td>{_fmt(f['estimate'])}</td>"
            f"<td>{_ci(f)}</td><td>{d['sil']}</td><td>{d['sil_estimate']}</td>"
            f"<td>{_fmt(d['fi_runs'])}</td><td>{_fmt(d['speedup'])}</td></tr>"
        )
    plan_rows = ["<tr><th>density</th><th>SIL target</th><th>FIT after</th><th>feasible</th><th>area %</th><th>power %</th>"
                 "<th>structures</th><th>protect all: area % / power %</th></tr>"]
    for label, d in report["densities"].items():
        for p in d["mitigation"]["plans"]:
            full = p["protect_all"]
            plan_rows.append(
                f"<tr><td>{html.escape(label)}</td><td>{p['sil_target']}</td><td>{_fmt(p['fit_after'])}</td><td>{_fmt(p['feasible'])}</td>"
                f"<td>{_fmt(p['area_overhead_percent'])}</td><td>{_fmt(p['power_overhead_percent'])}</td>"
                f"<td>{html.escape(', '.join(f'{k}: {v:,}' for k, v in p['structures'].items()))}</td>"
                f"<td>{full['technique']}: {_fmt(full['area_overhead_percent'])} / {_fmt(full['power_overhead_percent'])}</td></tr>"
            )
    margin_rows = ["<tr><th>density</th><th>margin</th><th>met</th><th>half-width / target</th><th>rounds</th>"
                   "<th>FI runs (Phase 2)</th><th>FI runs (Phase 1)</th><th>speedup</th><th>speedup (Phase 2 only)</th></tr>"]
    for label, d in report["densities"].items():
        m = d.get("margin")
        if m is None:
            continue
        margin_rows.append(
            f"<tr><td>{html.escape(label)}</td><td>{html.escape(m['margin'])} {_fmt(m['error_margin'])}</td>"
            f"<td>{'yes' if m['met'] else 'NOT MET'}</td><td>{_fmt(m['ratio'])}</td>"
            f"<td>{m['rounds']} of at most {m['max_rounds']}</td><td>{_fmt(d['fi_runs'])}</td>"
            f"<td>{_fmt(d['fi_runs_phase1'])}</td><td>{_fmt(d['speedup'])}</td><td>{_fmt(d['speedup_phase2'])}</td></tr>"
        )
    dist = report["cef_distribution"]
    shares = dist.get("entry_shares")
    share_line = [] if shares is None else [
        "<p>Entries (A3): " + " · ".join(
            f"CEF &gt; {t}: {v['all']:.2%} of all 2<sup>a</sup> entries' bits, {v['in_use']:.2%} of the entries in use"
            for t, v in shares["share"].items()) + "</p>"]
    body = head + [
        "<h2>SDC-C probability, FIT and SIL</h2>",
        "<p>SIL is judged on the upper end of the FIT interval; intervals: "
        + html.escape(next(iter(report["densities"].values()), {}).get("interval_method", "")) + ".</p>",
        "<table>" + "".join(rows) + "</table>",
        *(["<h2>Phase 2 rounds and the error margin</h2>", "<table>" + "".join(margin_rows) + "</table>"]
          if len(margin_rows) > 1 else []),
        "<h2>CEF distribution</h2>",
        f"<p>CEF 0: {dist['fraction_cef_0']:.2%} of bits · CEF &gt; 6: {dist['fraction_cef_gt_6']:.2%} · "
        f"CEF &gt; 10: {dist['fraction_cef_gt_10']:.2%} · mean {dist['mean']:.3g} · max {dist['max']}</p>",
        *share_line,
        *_cef_over_html(report),
        "<h2>Mitigation plans (cheapest technique assignment per SIL target)</h2>",
        "<table>" + "".join(plan_rows) + "</table>",
    ]
    body += mcu_html(report)
    for title, svg in _figures(report, density_figures or {}):
        body.append(f"<h2>{html.escape(title)}</h2><figure>{svg}</figure>")
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse;font-size:13px}"
             "td,th{border:1px solid #ccc;padding:3px 6px;text-align:right}figure{margin:0}")
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>CEF campaign report</title>"
            f"<style>{style}</style></head><body>" + "\n".join(body) + "</body></html>\n")


def report_json_bytes(report: dict) -> bytes:
    """The canonical serialization of a report.json (a campaign's or a study's)."""
    return (json.dumps(report, sort_keys=True, indent=2, allow_nan=False) + "\n").encode()
