"""A study's report (SPEC §14): ``report.json``, ``table.csv`` and ``report.html``, built
from the campaigns' report.json (SPEC §11) alone, so the same study gives the same bytes
in process and through the service.

The statistics that issue 11 refines (Phase 1 runs beside Phase 2 runs, speedup with and
without Phase 1, "cef over X" at fixed f and pooled) are isolated in the functions
:func:`campaign_runs`, :func:`relative_error` and :func:`cef_over`; once
``cefsim.analysis.compare`` exists they are the only places to change.
"""

from __future__ import annotations

import csv
import html
import io
import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .analysis.compare import FIXED_FRACTIONS, MEAN_GRID, PAPER_POOLS, compare_curves, geometric_mean, pool
from .analysis.fit import SIL_BOUNDS
from .analysis.report import _label_axes, _pyplot, _svg, plain, report_json_bytes
from .spec import density_label
from .study import design_axes, estimate_campaign, same_inputs_key

MODE_PREFERENCE = ("exhaustive", "cef-aware", "uniform")  # whose curves and FIT stand for a design point


# ---------------------------------------------------------------------------------------
# Statistics issue 11 replaces


def campaign_runs(report: dict, label: str) -> dict[str, Any]:
    """FI runs of one density: ``fi_runs`` (Phase 2), ``fi_runs_phase1`` (one per fault
    site where the mode needs CEF: cef-aware), ``speedup`` = exhaustive runs / (Phase 1 +
    Phase 2 runs) and ``speedup_phase2`` = exhaustive runs / Phase 2 runs (SPEC §6).
    Reads ``fi_runs_phase1`` from the report once campaigns carry it."""
    d = report["densities"][label]
    phase2 = int(d["fi_runs"])
    mode = report["spec"]["mode"]
    phase1 = d.get("fi_runs_phase1")
    if phase1 is None:
        phase1 = int(report["fault_sites"]) if mode == "cef-aware" else 0
    exhaustive = int(d.get("fi_runs_exhaustive") or int(report["fault_sites"]) * int(d["environments"]))
    return {
        "fi_runs": phase2,
        "fi_runs_phase1": int(phase1),
        "speedup": exhaustive / (phase1 + phase2) if phase1 + phase2 else None,
        "speedup_phase2": exhaustive / phase2 if phase2 else None,
    }


def relative_error(estimate: float, exact: float) -> float | None:
    """|estimate − exact| / exact; None when the exact value is 0 (then see the absolute error)."""
    return abs(estimate - exact) / exact if exact > 0 else None


def cef_over(curves: Mapping[str, dict], other: str) -> dict[str, Any]:
    """"cef over X" on one density's curves (:func:`~cefsim.analysis.compare.compare_curves`):
    the ratios at the fixed fractions, their geometric mean over :data:`MEAN_GRID`
    where finite and non-zero with the number of points used, and the fraction at which
    each curve's remaining FIT reaches 0."""
    c = compare_curves(curves["cef"], curves[other], grid=MEAN_GRID, fixed=FIXED_FRACTIONS)
    return {"at": c["at"], "geomean": c["mean"], "points": c["points"],
            "f_zero_cef": c["zero_at"]["cef"], "f_zero_other": c["zero_at"]["other"]}


# ---------------------------------------------------------------------------------------
# The table


def _axis_words(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value, sort_keys=True)


def density_labels(report: dict) -> list[str]:
    """A campaign report's density labels in its spec's order."""
    return [density_label(v) for v in report["spec"]["environments"]["densities"]]


def _references(study, reports: Mapping[str, dict]) -> dict[str, str]:
    """same-inputs key → id of the exhaustive campaign on those inputs (first in study order)."""

    refs: dict[str, str] = {}
    for c in study.unique:
        if c.spec.mode == "exhaustive" and c.campaign_id in reports:
            refs.setdefault(same_inputs_key(c.spec), c.campaign_id)
    return refs


def study_table(study, reports: Mapping[str, dict]) -> list[dict]:
    """One row per campaign × density (SPEC §14), campaigns in study order."""

    refs = _references(study, reports)
    rows = []
    for c in study.campaigns:
        report = reports[c.campaign_id]
        ref = refs.get(same_inputs_key(c.spec))
        for label in density_labels(report):
            d = report["densities"][label]
            row = {
                "axes": {p: v for p, v in c.axis_values.items()},
                "campaign": c.campaign_id,
                "robot": c.spec.robot,
                "accelerator": c.spec.accelerator,
                "mode": c.spec.mode,
                "density": label,
                "density_percent": d["density_percent"],
                "bits_cdm": report["bits_cdm"],
                "fault_sites": report["fault_sites"],
                "p_sdc": d["p_sdc"],
                "fit": d["fit"],
                "sil": d["sil"],
                **campaign_runs(report, label),
                "error_vs_exhaustive": None,
            }
            if ref is not None and ref != c.campaign_id and label in reports[ref]["densities"]:
                exact = reports[ref]["densities"][label]["p_sdc"]["estimate"]
                row["error_vs_exhaustive"] = {
                    "exhaustive_campaign": ref,
                    "p_sdc_exhaustive": exact,
                    "abs_error": abs(d["p_sdc"]["estimate"] - exact),
                    "rel_error": relative_error(d["p_sdc"]["estimate"], exact),
                }
            rows.append(row)
    return rows


TABLE_COLUMNS = ("campaign", "robot", "accelerator", "mode", "density", "density_percent", "bits_cdm", "fault_sites",
                 "p_sdc", "p_sdc_ci_low", "p_sdc_ci_high", "fit", "fit_ci_low", "fit_ci_high", "sil", "fi_runs",
                 "fi_runs_phase1", "speedup", "speedup_phase2", "rel_error_vs_exhaustive", "abs_error_vs_exhaustive")


def table_csv(report: dict) -> bytes:
    """table.csv: the table's rows, axis values first (axes other than robot, accelerator, mode)."""
    axes = [p for p in report["campaigns"]["axes"] if p not in ("robot", "accelerator", "mode")]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([*axes, *TABLE_COLUMNS])
    num = lambda v: "" if v is None else repr(v) if isinstance(v, float) else str(v)
    for r in report["table"]:
        err = r["error_vs_exhaustive"] or {}
        values = {
            **{k: r[k] for k in ("campaign", "robot", "accelerator", "mode", "density", "density_percent", "bits_cdm",
                                 "fault_sites", "sil", "fi_runs", "fi_runs_phase1", "speedup", "speedup_phase2")},
            "p_sdc": r["p_sdc"]["estimate"], "p_sdc_ci_low": r["p_sdc"]["ci_low"], "p_sdc_ci_high": r["p_sdc"]["ci_high"],
            "fit": r["fit"]["estimate"], "fit_ci_low": r["fit"]["ci_low"], "fit_ci_high": r["fit"]["ci_high"],
            "rel_error_vs_exhaustive": err.get("rel_error"), "abs_error_vs_exhaustive": err.get("abs_error"),
        }
        writer.writerow([_axis_words(r["axes"][a]) for a in axes] + [num(values[c]) for c in TABLE_COLUMNS])
    return buf.getvalue().encode()


# ---------------------------------------------------------------------------------------
# Heuristics and Pareto


def _design_points(study, reports: Mapping[str, dict]) -> dict[str, str]:
    """same-inputs key → the campaign that stands for that design (exhaustive first)."""

    best: dict[str, str] = {}
    rank = {m: i for i, m in enumerate(MODE_PREFERENCE)}
    for c in study.unique:
        key = same_inputs_key(c.spec)
        held = best.get(key)
        if held is None or rank[c.spec.mode] < rank[reports[held]["spec"]["mode"]]:
            best[key] = c.campaign_id
    return best


def heuristics_section(study, reports: Mapping[str, dict]) -> dict:
    """"cef over X" per design point and density, per accelerator (geometric mean over its
    design points and densities) and pooled as the paper pools (SPEC §8). Curves come from
    the exhaustive campaign of a design when the study has one (exact per-bit P(SDC-C)),
    else from its cef-aware one (group estimates; ``ideal`` is then estimated too)."""
    points = []
    for campaign_id in _design_points(study, reports).values():
        report = reports[campaign_id]
        if report["spec"]["mode"] == "uniform":
            continue  # a uniform campaign's per-bit model is too thin to rank heuristics on
        for label, d in ((x, report["densities"][x]) for x in density_labels(report)):
            curves = d["mitigation"]["curves"]
            points.append({
                "campaign": campaign_id, "robot": report["spec"]["robot"], "accelerator": report["accelerator"],
                "mode": report["spec"]["mode"], "density": label,
                "ideal_source": d["mitigation"].get("ideal_source"),
                "cef_over": {h: cef_over(curves, h) for h in curves if h != "cef"},
            })
    per_accelerator: dict[str, dict] = {}
    for acc in sorted({p["accelerator"] for p in points}):
        mine = [p for p in points if p["accelerator"] == acc]
        names = sorted({h for p in mine for h in p["cef_over"]})
        per_accelerator[acc] = {
            h: {
                "geomean": geometric_mean([p["cef_over"][h]["geomean"] for p in mine if h in p["cef_over"]]),
                "at": {f: geometric_mean([p["cef_over"][h]["at"][f] for p in mine if h in p["cef_over"]])
                       for f in (f"{x:g}" for x in FIXED_FRACTIONS)},
                "design_points": sum(h in p["cef_over"] for p in mine),
            }
            for h in names
        }
    # pooled across accelerators as the paper pools (cefsim.analysis.compare.pool, which
    # reproduces the paper's 12.30 / 9.60 / 4.23 from its per-accelerator figures)
    figures = {h: {a: per_accelerator[a][h]["geomean"] for a in per_accelerator if h in per_accelerator[a]}
               for h in PAPER_POOLS}
    pooled = {h: {"accelerators": p["accelerators"], "geomean": p["value"], "missing": p["missing"]}
              for h, p in pool(figures, PAPER_POOLS).items()}
    return {"fractions": list(FIXED_FRACTIONS), "geomean_fractions": f"{MEAN_GRID[0]:g} to "
            f"{MEAN_GRID[-1]:g} step 0.01", "points": points, "per_accelerator": per_accelerator,
            "pooled": pooled}


def _front(points: list[dict], x: str, y: str) -> list[int]:
    """Indices of the points no other point beats on both ``x`` and ``y`` (lower is better)."""
    order = sorted(range(len(points)), key=lambda i: (points[i][x], points[i][y]))
    front, best = [], math.inf
    for i in order:
        if points[i][y] < best:
            front.append(i)
            best = points[i][y]
    return sorted(front)


def pareto_section(study, reports: Mapping[str, dict]) -> dict:
    """FIT (upper end of its interval) against ``bits_cdm`` per design and density, and
    FIT after each SIL plan against its area overhead; the non-dominated points marked."""

    axes = design_axes(study)
    by_id = {c.campaign_id: c for c in study.unique}
    storage, plans = [], []
    for campaign_id in _design_points(study, reports).values():
        report = reports[campaign_id]
        values = {p: by_id[campaign_id].axis_values[p] for p in axes}
        for label, d in ((x, report["densities"][x]) for x in density_labels(report)):
            base = {"campaign": campaign_id, "axes": values, "accelerator": report["accelerator"],
                    "robot": report["spec"]["robot"], "density": label}
            storage.append({**base, "bits_cdm": report["bits_cdm"], "fit": d["fit"]["ci_high"]})
            for plan in d["mitigation"]["plans"]:
                plans.append({**base, "sil_target": plan["sil_target"], "feasible": plan["feasible"],
                              "area_overhead_percent": plan["area_overhead_percent"], "fit": plan["fit_after"]})
    for group in (storage, plans):
        for row in group:
            row["pareto"] = False
    for label in sorted({r["density"] for r in storage}):
        rows = [r for r in storage if r["density"] == label]
        for i in _front(rows, "bits_cdm", "fit"):
            rows[i]["pareto"] = True
        rows = [r for r in plans if r["density"] == label]
        for i in _front(rows, "area_overhead_percent", "fit"):
            rows[i]["pareto"] = True
    return {"design_axes": axes, "storage": storage, "plans": plans}


# ---------------------------------------------------------------------------------------
# The paper's figures beside ours


def _reading(paper: float | None, measured: float | None, note: str) -> str:
    if measured is None:
        return "Not measured: " + note
    if paper is None or paper == 0:
        return note
    ratio = measured / paper
    if 0.9 <= ratio <= 1.1:
        words = "within 10 % of the paper's figure"
    elif ratio > 1:
        words = f"{ratio:.3g}× the paper's figure"
    else:
        words = f"{1 / ratio:.3g}× below the paper's figure"
    return f"Ours is {words}. {note}"


def _rows_of(table: list[dict], **match) -> list[dict]:
    return [r for r in table if all(r[k] == v for k, v in match.items())]


def _paper_row(row_id: str, claim: str, paper: Any, measured: Any, how: str, note: str, *, compare=None) -> dict:
    num = compare if compare is not None else (paper if isinstance(paper, (int, float)) else None)
    m = measured if isinstance(measured, (int, float)) else None
    return {"id": row_id, "claim": claim, "paper": paper, "measured": measured, "how": how,
            "reading": _reading(num, m, note) if m is not None or measured is None else note}


def _cef_share(reports: Mapping[str, dict], study, accelerator: str, key: str) -> float | None:
    values = {c.campaign_id: reports[c.campaign_id]["cef_distribution"][key]
              for c in study.unique if c.spec.accelerator == accelerator}
    return float(np.mean(list(values.values()))) if values else None


def _cpu_hours(study, mode: str, accelerator: str | None = None) -> float | None:

    picked = [c for c in study.unique if c.spec.mode == mode and (accelerator is None or c.spec.accelerator == accelerator)]
    if not picked:
        return None
    return float(np.mean([estimate_campaign(c.spec).cpu_seconds for c in picked]) / 3600)


def paper_section(study, reports: Mapping[str, dict], table: list[dict], heuristics: dict) -> list[dict]:
    """One row per SPEC §9 claim and per figure of the paper's results section (§6)."""

    rows = []
    cef_rows = _rows_of(table, mode="cef-aware")
    speedups = [r["speedup"] for r in cef_rows]
    errs = [r["error_vs_exhaustive"]["rel_error"] for r in cef_rows
            if r["error_vs_exhaustive"] and r["error_vs_exhaustive"]["rel_error"] is not None]
    rows.append(_paper_row(
        "speedup_cef_aware", "CEF-aware FI: fewer FI runs than exhaustive (geometric mean) at 2.5 % error", 23_000.0,
        geometric_mean(speedups),
        f"geometric mean over {len(cef_rows)} cef-aware campaign × density rows of exhaustive runs / (Phase 1 + "
        f"Phase 2 runs); measured relative error vs exhaustive: max {max(errs):.3g} over {len(errs)} rows" if errs else
        f"geometric mean over {len(cef_rows)} cef-aware campaign × density rows of exhaustive runs / (Phase 1 + Phase 2 runs)",
        "The speedup grows with bits × environments (the exhaustive count) while CEF-aware runs grow with the number of "
        "CEF groups, so a smaller motion set or fewer environments give a smaller speedup; our count includes one "
        "Phase 1 run per fault site."))
    uni_rows = _rows_of(table, mode="uniform")
    rows.append(_paper_row(
        "speedup_uniform", "Uniform statistical FI: a similar speedup as CEF-aware FI", None,
        geometric_mean([r["speedup"] for r in uni_rows]),
        f"geometric mean over {len(uni_rows)} uniform campaign × density rows",
        "The paper gives no number; uniform FI needs no Phase 1, so its ratio counts Phase 2 runs only."))
    for phase, mode, paper, words in (
        ("phase1", "cef-aware", "1–2", "Phase 1 of CEF-aware FI, CPU hours per accelerator"),
        ("phase2", "cef-aware", "< 2", "Phase 2 of CEF-aware FI, CPU hours per accelerator"),
        ("exhaustive", "exhaustive", "18,000–24,000", "Exhaustive FI, CPU hours per accelerator")):
        model = estimate_campaign(study.unique[0].spec).model if study.unique else "cost model"
        value = _cpu_hours(study, mode)
        how = (f"mean predicted cpu_seconds of the study's {mode} campaigns by the cost model ({model}), "
               "whole campaign; report.json holds no times (same bytes in process and in the service); "
               "bench/study.py prints the measured CPU time")
        rows.append(_paper_row(f"cpu_hours_{phase}", words, paper, value, how,
                               "Our engine decodes only the fault sites with a non-empty critical space and batches "
                               "environments as bit masks, where the paper ran a Python simulator per FI run.",
                               compare={"phase1": 1.5, "phase2": 2.0, "exhaustive": 21_000.0}[phase]))
    pooled = heuristics["pooled"]
    for h, paper, words in (("uniform", 12.3, "uniform"), ("bit_position", 9.6, "bit-position"),
                            ("access_frequency", 4.2, "access-frequency")):
        accs = ", ".join(pooled[h]["accelerators"]) if h in pooled else ""
        rows.append(_paper_row(
            f"cef_over_{h}_pooled", f"CEF-aware selection: lower FIT than {words} selection for the same protected memory",
            paper, pooled.get(h, {}).get("geomean"),
            f"geometric mean over {accs or 'no accelerator'} of the per-accelerator geometric mean of FIT left by "
            f"{h} / FIT left by cef, f from {heuristics['geomean_fractions']}",
            "The ratio depends on how concentrated P(SDC-C) is in few structures; our f grid is documented, the paper's is not."))
    for acc, key, paper, claim in (
        ("A1", "fraction_cef_0", 0.20, "A1: 20 % of bits have CEF 0"),
        ("A4", "fraction_cef_0", 0.99, "A4: over 99 % of bits have CEF 0"),
        ("A2", "fraction_cef_gt_6", 0.20, "A2: 20 % of bits have CEF > 6"),
        ("A3", "fraction_cef_gt_10", 0.15, "A3: 15 % of bits have CEF > 10"),
        ("A3_scaled", "fraction_cef_gt_10", None, "A3_scaled: share of bits with CEF > 10 (over all 2^a entries)")):
        rows.append(_paper_row(
            f"cef_share_{acc}_{key}", claim, paper, _cef_share(reports, study, acc, key),
            f"cef_distribution.{key} of the {acc} campaigns, mean over robots (all fault sites, all entries)",
            "Shares of A3/A3_scaled are over all 2^a entries, unused ones included; a share over the entries in use "
            "needs the image and is not in report.json today." if acc.startswith("A3") else
            "The share follows the robot's swept volume and the grid; the paper's is read off its CDF figure."))
    per_acc = heuristics["per_accelerator"]
    figures = (
        ("A1", ("cs_volume", "bit_position", "uniform"), (52.35,), "A1: cef over CS_volume, bit position and uniform (pooled)"),
        ("A2", ("cs_volume", "bit_position", "box_volume", "uniform"), (1.25, 1.76, 2.10, 2.46), "A2: cef over"),
        ("A3_scaled", ("cs_volume", "access_frequency", "uniform"), (1.07, 1.90, 18.89), "A3_scaled: cef over"),
        ("A4", ("cs_volume", "uniform"), (1.02, 9.41), "A4: cef over"),
    )
    for acc, others, papers, claim in figures:
        mine = per_acc.get(acc, {})
        if len(papers) == 1:
            value = geometric_mean([mine[h]["geomean"] for h in others if h in mine]) if mine else None
            rows.append(_paper_row(f"cef_over_{acc}", claim, papers[0], value,
                                   f"geometric mean over {', '.join(others)} of the {acc} cef-over-X geometric means",
                                   "The paper pools three heuristics into one figure; we give the same pooling."))
            continue
        for h, paper in zip(others, papers):
            rows.append(_paper_row(f"cef_over_{h}_{acc}", f"{claim} {h}", paper, mine.get(h, {}).get("geomean"),
                                   f"geometric mean over the {acc} design points and densities of FIT left by {h} / "
                                   f"FIT left by cef (f from {heuristics['geomean_fractions']})",
                                   "Same selection, our motion set and environments."))
    for acc, paper in (("A1", 1.60), ("A2", 1.66), ("A3_scaled", 0.79), ("A4", 0.83)):
        ideal = per_acc.get(acc, {}).get("ideal", {}).get("geomean")
        # The paper words 0.79/0.83 as "cef: lower FIT than ideal", the inverse of 1.60/1.66.
        inverse = acc in ("A3_scaled", "A4")
        rows.append(_paper_row(
            f"ideal_{acc}", f"{acc}: CEF-aware vs ideal selection", paper, None if ideal is None else 1.0 / ideal,
            "FIT left by cef / FIT left by ideal, geometric mean over the f grid (ideal ranks by exact P(SDC-C) "
            "when the study has the exhaustive campaign, else by estimated per-bit P(SDC-C))",
            "Ideal is optimal on the model it ranks by, so this ratio is at least 1 (cef leaves more FIT); the paper's "
            "1.60/1.66 read the same way, its 0.79/0.83 ('lower FIT than ideal') as the inverse, 1.27/1.20, "
            "which is what ours is set beside.", compare=1.0 / paper if inverse else paper))
    a3 = _rows_of(table, accelerator="A3")
    a3_pref = [r for r in a3 if r["mode"] == "exhaustive"] or [r for r in a3 if r["mode"] == "cef-aware"] or a3
    rows.append(_paper_row(
        "fit_A3", "A3: FIT well below the highest SIL requirement (0.1 FIT)", 0.1,
        geometric_mean([r["fit"]["estimate"] for r in a3_pref]) if a3_pref else None,
        f"geometric mean of the FIT estimate over {len(a3_pref)} A3 {a3_pref[0]['mode'] if a3_pref else ''} rows "
        "(robots × densities), N = 1",
        "A3 keeps 128 CDCs of 2^a entries each and reloads every query (N = 1), so its FIT is tiny whatever the robot."))
    for acc, paper in (("A1", 2e6), ("A4", 2e6), ("A2", 2e5), ("A3", 15e3)):
        picked = [c for c in study.unique if c.spec.accelerator == acc and c.spec.mode == "cef-aware"]
        ms = [max((g["sampled"] for d in reports[c.campaign_id]["densities"].values() for g in d["cef_groups"]),
                  default=0) for c in picked]
        policy = sorted({c.spec.m_policy for c in picked})
        rows.append(_paper_row(
            f"M_{acc}", f"{acc}: M, bits sampled per CEF group (paper: one M from the highest-CEF group)", paper,
            float(max(ms)) if ms else None,
            f"largest number of bits sampled in one CEF group over the {acc} cef-aware campaigns (m_policy "
            f"{', '.join(policy) or '–'})",
            "Per-group Leveugle M is capped by the group's size, which at our scale is far below the paper's "
            "population; the paper sizes M on bits × environments of the highest-CEF group."))
    return rows


# ---------------------------------------------------------------------------------------
# The report


def study_report(study, reports: Mapping[str, dict]) -> dict:
    """report.json of a study (SPEC §14) from its campaigns' report.json (by content id,
    as :func:`canonical_reports` gives them). No times, paths or hosts: the same study
    gives the same bytes everywhere."""
    table = study_table(study, reports)
    heuristics = heuristics_section(study, reports)
    return plain({
        "study": study.spec.canonical(),
        "campaigns": {
            "axes": {p: list(v) for p, v in study.axes.items()},
            "base": study.base,
            "items": [{"campaign": c.campaign_id, "axis_values": c.axis_values} for c in study.campaigns],
            "unique": len(study.unique),
        },
        "table": table,
        "heuristics": heuristics,
        "pareto": pareto_section(study, reports),
        "paper": paper_section(study, reports, table, heuristics),
    })


def canonical_reports(reports: Mapping[str, dict]) -> dict[str, dict]:
    """Campaign reports as read back from their report.json bytes (keys sorted), so
    everything iterated over them (heuristics, densities) runs in one order whether they
    come from memory (in process) or from the stored files (service)."""
    return {k: json.loads(report_json_bytes(v)) for k, v in reports.items()}


def study_bundle(study, reports: Mapping[str, dict]) -> dict[str, bytes]:
    """``{report.json, report.html, table.csv}`` of a study."""
    reports = canonical_reports(reports)
    report = study_report(study, reports)
    return {
        "report.json": report_json_bytes(report),
        "report.html": render_study_html(report, reports).encode(),
        "table.csv": table_csv(report),
    }


# ---------------------------------------------------------------------------------------
# report.html


def _fmt(x, digits=4) -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    if isinstance(x, int):
        return f"{x:,}"
    return html.escape(str(x))


def _grid(plt, n_rows: int, n_cols: int, w: float = 3.2, h: float = 2.6):
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(max(4.0, w * n_cols), h * n_rows), squeeze=False)
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.1, top=0.9, wspace=0.3, hspace=0.55)
    return fig, axes


def _preferred(report: dict, reports: Mapping[str, dict], robot: str, accelerator: str) -> dict | None:
    """The campaign report that stands for (robot, accelerator): exhaustive first."""
    found = {}
    for item in report["campaigns"]["items"]:
        r = reports[item["campaign"]]
        if r["spec"]["robot"] == robot and r["accelerator"] == accelerator:
            found.setdefault(r["spec"]["mode"], r)
    return next((found[m] for m in MODE_PREFERENCE if m in found), None)


def _figures(report: dict, reports: Mapping[str, dict]) -> list[tuple[str, str, str]]:
    plt = _pyplot()
    table = report["table"]
    robots = list(dict.fromkeys(r["robot"] for r in table))
    accs = list(dict.fromkeys(r["accelerator"] for r in table))
    out = []

    fig, axes = _grid(plt, 1, len(accs))
    for ax, acc in zip(axes[0], accs):
        for robot in robots:
            r = _preferred(report, reports, robot, acc)
            if r is None:
                continue
            dist = r["cef_distribution"]
            ax.step(dist["cef"], np.cumsum(dist["bits"]) / max(sum(dist["bits"]), 1), where="post", label=robot)
        ax.set_xscale("symlog")
        _label_axes(ax, "CEF", "fraction of bits ≤ CEF", acc)
    out.append(("CEF distributions", "The cumulative share of bits by CEF per accelerator, one line per robot: a "
                "curve that jumps high at CEF 0 means most bits cannot cause an SDC-C.", _svg(fig)))
    plt.close(fig)

    fig, axes = _grid(plt, len(robots), len(accs))
    for i, robot in enumerate(robots):
        for j, acc in enumerate(accs):
            ax = axes[i][j]
            r = _preferred(report, reports, robot, acc)
            if r is not None:
                for label, d in ((x, r["densities"][x]) for x in density_labels(r)):
                    # Groups with no SDC-C seen have no place on a log axis.
                    g = [x for x in d["cef_groups"] if x["p_sdc"] and x["cef"] > 0]
                    ax.plot([x["cef"] for x in g], [x["p_sdc"] for x in g], "o-", ms=2, lw=0.8, label=label)
                ax.set_xscale("symlog")
            _label_axes(ax, "CEF", "P(SDC-C)", f"{robot}:{acc} ({r['spec']['mode'] if r else '–'})", log_y=True,
                        legend=(i == 0 and j == 0))
    out.append(("SDC-C probability vs CEF", "P(SDC-C) of each CEF group per robot and accelerator, one line per "
                "density: rising lines mean CEF ranks bits by how likely they are to hide a collision.", _svg(fig)))
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    fig.subplots_adjust(left=0.12, right=0.98, bottom=0.12, top=0.92)
    markers = dict(zip(accs, "osd^vP*X"))
    for mode, color in (("cef-aware", "tab:blue"), ("uniform", "tab:orange")):
        for acc in accs:
            pts = [(r["speedup"], 100 * r["error_vs_exhaustive"]["rel_error"]) for r in table
                   if r["mode"] == mode and r["accelerator"] == acc and r["error_vs_exhaustive"]
                   and r["error_vs_exhaustive"]["rel_error"] is not None and r["speedup"]]
            if pts:
                ax.scatter(*zip(*pts), color=color, marker=markers[acc], s=18, label=f"{mode} {acc}")
    ax.axhline(2.5, ls="--", color="grey", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("symlog", linthresh=1.0)
    _label_axes(ax, "speedup over exhaustive (runs incl. Phase 1)", "relative error of P(SDC-C) vs exhaustive (%)",
                "Error vs speedup", legend=bool(ax.collections))
    out.append(("FI speedup vs error", "Each point is one campaign × density measured against the exhaustive "
                "campaign on the same inputs: further right is cheaper, lower is more accurate; the dashed line is "
                "the paper's 2.5 % margin.", _svg(fig)))
    plt.close(fig)

    points = report["heuristics"]["points"]
    heur_accs = [a for a in accs if any(p["accelerator"] == a for p in points)]
    if heur_accs:
        fig, axes = _grid(plt, 1, len(heur_accs), w=3.6, h=3.0)
        for ax, acc in zip(axes[0], heur_accs):
            p = next(p for p in points if p["accelerator"] == acc)
            curves = reports[p["campaign"]]["densities"][p["density"]]["mitigation"]["curves"]
            summary = report["heuristics"]["per_accelerator"][acc]
            for name, c in curves.items():
                y = [x if x is not None else np.nan for x in c["reduction"]]
                extra = "" if name == "cef" else f" (cef ×{_fmt(summary.get(name, {}).get('geomean'), 3)})"
                ax.plot(c["fraction"], y, label=name + extra, lw=1.8 if name == "cef" else 1.0)
            _label_axes(ax, "protected fraction of bits", "FIT reduction (×)",
                        f"{acc}: {p['robot']} {p['density']}", log_y=True)
        out.append(("FIT reduction vs protected fraction", "How far each selection heuristic cuts FIT for a given "
                    "share of protected bits (one robot and density per accelerator); the legend gives 'cef over X', "
                    "the geometric mean over all the study's robots and densities.", _svg(fig)))
        plt.close(fig)

    labels = list(dict.fromkeys(r["density"] for r in table))
    fig, axes = _grid(plt, 1, len(robots), w=4.0, h=3.2)
    for ax, robot in zip(axes[0], robots):
        width = 0.8 / max(len(labels), 1)
        for k, label in enumerate(labels):
            ys = []
            for acc in accs:
                r = _preferred(report, reports, robot, acc)
                ys.append(max(r["densities"][label]["fit"]["ci_high"], 1e-6) if r and label in r["densities"] else np.nan)
            ax.bar(np.arange(len(accs)) + k * width, ys, width, label=label)
        for level, bound in SIL_BOUNDS.items():
            ax.axhline(bound, ls="--", lw=0.6, color="grey")
            ax.text(len(accs) - 0.5, bound, f"SIL {level}", fontsize=6, va="bottom", ha="right")
        ax.set_xticks(np.arange(len(accs)) + 0.4 - width / 2, accs, fontsize=7)
        _label_axes(ax, "accelerator", "FIT (upper end)", robot, log_y=True)
    out.append(("FIT and SIL", "FIT (upper end of its interval) per robot, accelerator and density against the IEC "
                "61508 bounds: a bar below a dashed line meets that SIL without protection.", _svg(fig)))
    plt.close(fig)

    pareto = report["pareto"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 3.8))
    fig.subplots_adjust(left=0.08, right=0.99, bottom=0.14, top=0.9, wspace=0.25)
    for acc in accs:
        s = [r for r in pareto["storage"] if r["accelerator"] == acc]
        ax.scatter([r["bits_cdm"] for r in s], [max(r["fit"], 1e-6) for r in s], s=14, label=acc, marker=markers[acc])
        p = [r for r in pareto["plans"] if r["accelerator"] == acc]
        bx.scatter([r["area_overhead_percent"] for r in p], [max(r["fit"], 1e-6) for r in p], s=14, label=acc,
                   marker=markers[acc])
    first = labels[0] if labels else None  # fronts are per density; one is drawn
    for axis, rows, x in ((ax, pareto["storage"], "bits_cdm"), (bx, pareto["plans"], "area_overhead_percent")):
        front = sorted((r[x], max(r["fit"], 1e-6)) for r in rows if r["pareto"] and r["density"] == first)
        if front:
            axis.plot(*zip(*front), "k:", lw=0.8, label=f"Pareto front, {first}")
    ax.set_xscale("log")
    _label_axes(ax, "bits_CDM", "FIT (upper end)", "FIT vs stored bits", log_y=True)
    _label_axes(bx, "area overhead (% of CDM)", "FIT after the SIL plan", "FIT vs area overhead", log_y=True)
    out.append(("Pareto", "Design points (each accelerator, robot and density) by storage and by protection area "
                "against FIT; the dotted line joins the points no other beats on both.", _svg(fig)))
    plt.close(fig)
    return out


def render_study_html(report: dict, reports: Mapping[str, dict]) -> str:
    """A self-contained page: the paper comparison, the table, the heuristics and the figures."""
    study = report["study"]
    axes = report["campaigns"]["axes"]
    head = [f"<h1>CEF study: {html.escape(study['name'])}</h1>",
            "<p>" + " × ".join(f"{html.escape(p)} ({len(v)})" for p, v in axes.items())
            + f" = {len(report['campaigns']['items'])} campaigns ({report['campaigns']['unique']} distinct).</p>"]
    paper = ["<tr><th>claim</th><th>paper</th><th>measured</th><th>how measured</th><th>reading</th></tr>"]
    for r in report["paper"]:
        paper.append(f"<tr><td>{html.escape(r['claim'])}</td><td>{_fmt(r['paper'])}</td><td>{_fmt(r['measured'])}</td>"
                     f"<td class=l>{html.escape(r['how'])}</td><td class=l>{html.escape(r['reading'])}</td></tr>")
    cols = ("robot", "accelerator", "mode", "density")
    rows = ["<tr>" + "".join(f"<th>{c}</th>" for c in cols) +
            "<th>P(SDC-C)</th><th>FIT</th><th>SIL</th><th>FI runs</th><th>Phase 1 runs</th><th>speedup</th>"
            "<th>error vs exhaustive</th></tr>"]
    for r in report["table"]:
        err = (r["error_vs_exhaustive"] or {}).get("rel_error")
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(r[c]))}</td>" for c in cols)
                    + f"<td>{_fmt(r['p_sdc']['estimate'])}</td><td>{_fmt(r['fit']['estimate'])}</td><td>{r['sil']}</td>"
                    f"<td>{_fmt(r['fi_runs'])}</td><td>{_fmt(r['fi_runs_phase1'])}</td><td>{_fmt(r['speedup'])}</td>"
                    f"<td>{'–' if err is None else f'{100 * err:.3g} %'}</td></tr>")
    heur = ["<tr><th>accelerator</th><th>X</th><th>cef over X (geomean)</th>"
            + "".join(f"<th>f = {f:g}</th>" for f in FIXED_FRACTIONS) + "</tr>"]
    for acc, by_h in report["heuristics"]["per_accelerator"].items():
        for h, v in by_h.items():
            heur.append(f"<tr><td>{acc}</td><td>{h}</td><td>{_fmt(v['geomean'], 3)}</td>"
                        + "".join(f"<td>{_fmt(v['at'][f'{f:g}'], 3)}</td>" for f in FIXED_FRACTIONS) + "</tr>")
    body = head + [
        "<h2>The paper's figures beside ours</h2>", "<table>" + "".join(paper) + "</table>",
    ]
    for title, sentence, svg in _figures(report, reports):
        body.append(f"<h2>{html.escape(title)}</h2><p>{html.escape(sentence)}</p><figure>{svg}</figure>")
    body += ["<h2>Selection heuristics: cef over X</h2>",
             "<p>FIT left by heuristic X divided by FIT left by CEF-aware selection at the same protected fraction; "
             "above 1 means CEF-aware selection protects better.</p>", "<table>" + "".join(heur) + "</table>",
             "<h2>All campaigns</h2>", "<table>" + "".join(rows) + "</table>"]
    style = ("body{font-family:sans-serif;max-width:1300px;margin:2em auto}table{border-collapse:collapse;font-size:12px}"
             "td,th{border:1px solid #ccc;padding:3px 6px;text-align:right}td.l{text-align:left}figure{margin:0}")
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>CEF study report</title>"
            f"<style>{style}</style></head><body>" + "\n".join(body) + "</body></html>\n")
