"""Studies (SPEC §14): a set of campaigns made from one base spec and axes.

A study spec names a ``base`` (a partial campaign spec) and ``axes`` (dotted spec paths
→ lists of values), or ``"preset": "paper"`` for the paper's evaluation. The study is
the Cartesian product of the axes applied to the base, in a fixed order (the axes in
the order given, the last one varying fastest), each campaign a full
:class:`~cefsim.spec.CampaignSpec` identified by its content (``spec.digest()``).
Campaigns equal by content appear once in :attr:`Study.unique`.

This module knows nothing of HTTP or SQL: ``cefsim study`` runs the campaigns in
process (:func:`run_study`), the service creates ordinary campaign rows from
:func:`expand_study` and builds the same report from their stored report.json.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .errors import ParameterError, require
from . import cost
from .spec import CampaignSpec, parse_spec

MAX_STUDY_CAMPAIGNS = 256
MAX_AXIS_VALUES = 256
PRESETS = ("paper",)

# The paper's evaluation (§5): 3 robots × 5 accelerators × 3 modes at paper scale.
PAPER_BASE: dict[str, Any] = {
    "motion_set": {"poses": 16_384, "motions": 32_768, "grid": 32, "seed": 1},
    "environments": {"densities": ["D1", "D2", "D3", "D4"], "count": 10_000, "seed": 2},
}
PAPER_AXES: dict[str, list[Any]] = {
    "robot": ["jaco2", "puma761", "al5d"],
    "accelerator": ["A1", "A2", "A3", "A3_scaled", "A4"],
    "mode": ["exhaustive", "cef-aware", "uniform"],
}

# Spec fields that only say how Phase 2 samples: campaigns differing only in these
# measure the same inputs, so an exhaustive one among them is the others' reference.
SAMPLING_FIELDS = ("mode", "confidence", "error_margin", "M", "m_policy", "expected_p", "margin", "max_rounds",
                   "max_fi_runs", "seed")


class StudySpec(BaseModel):
    """A study as submitted (SPEC §14)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field("study", min_length=1, max_length=200, description="a name for people")
    preset: Literal["paper"] | None = Field(None, description="'paper': the paper's axes, D1–D4, 10,000 environments")
    base: dict[str, Any] = Field(default_factory=dict, description="a partial campaign spec (SPEC §10)")
    axes: dict[str, list[Any]] = Field(default_factory=dict, description="dotted spec path → values")

    def canonical(self) -> dict[str, Any]:
        return json.loads(self.model_dump_json())

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.canonical(), sort_keys=True).encode()).hexdigest()


@dataclass(frozen=True)
class StudyCampaign:
    """One point of the study's product: its axis values and its full spec."""

    axis_values: dict[str, Any]
    spec: CampaignSpec

    @property
    def campaign_id(self) -> str:
        """Content id: the spec's digest (equal specs, equal ids, in process and in the service)."""
        return self.spec.digest()


@dataclass(frozen=True)
class Study:
    spec: StudySpec
    axes: dict[str, list[Any]]  # effective axes (preset merged)
    base: dict[str, Any]  # effective base (preset merged)
    campaigns: list[StudyCampaign] = field(default_factory=list)

    @property
    def unique(self) -> list[StudyCampaign]:
        """Campaigns by content, first occurrence order: each runs once."""
        seen: dict[str, StudyCampaign] = {}
        for c in self.campaigns:
            seen.setdefault(c.campaign_id, c)
        return list(seen.values())


def _models_of(annotation) -> list[type[BaseModel]]:
    """The pydantic models a field holds (``X``, ``X | None``, ``Annotated[X, ...]``, the
    variants of a union such as a fault model's kinds)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    found: list[type[BaseModel]] = []
    for arg in typing.get_args(annotation):
        found.extend(m for m in _models_of(arg) if m not in found)
    return found


def allowed_axis_paths(model: type[BaseModel] = CampaignSpec, prefix: str = "") -> list[str]:
    """Every dotted path of the campaign spec an axis may name: each field, and each
    field of a nested object (``motion_set``, ``motion_set.grid``, ``fault_model``, ...;
    for a union of objects, the fields of every variant)."""
    paths: list[str] = []
    for name, info in model.model_fields.items():
        path = f"{prefix}{name}"
        paths.append(path)
        for nested in _models_of(info.annotation):
            paths.extend(p for p in allowed_axis_paths(nested, f"{path}.") if p not in paths)
    return paths


def _deep_merge(base: dict, over: Mapping) -> dict:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _set_path(spec: dict, path: str, value: Any) -> None:
    *parents, leaf = path.split(".")
    node = spec
    for part in parents:
        child = node.get(part)
        if not isinstance(child, dict):
            child = node[part] = {}
        node = child
    node[leaf] = copy.deepcopy(value)


def _value_words(value: Any) -> str:
    return json.dumps(value, sort_keys=True)


def parse_study(data: Any) -> StudySpec:
    """Validate a study dict (shape only), raising :class:`ParameterError` naming the field."""
    try:
        return StudySpec.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "study"
        allowed = "name, preset, base, axes (SPEC §14)" if first["type"] == "extra_forbidden" else None
        if first["type"] == "literal_error":
            allowed = ", ".join(PRESETS)
        raise ParameterError(where, first["msg"], allowed) from None


def expand_study(data: Any) -> Study:
    """The study's campaigns, each validated by :func:`cefsim.spec.parse_spec`.

    Refuses (``ParameterError``): an unknown axis path (naming the allowed ones), an
    empty or overlong axis, more than :data:`MAX_STUDY_CAMPAIGNS` campaigns, and any
    campaign spec that ``parse_spec`` refuses — the field then reads
    ``axes.<path>=<value>: <spec field>`` or ``base.<spec field>``.
    """
    study = data if isinstance(data, StudySpec) else parse_study(data)
    base, axes = {}, {}
    if study.preset == "paper":
        base, axes = copy.deepcopy(PAPER_BASE), copy.deepcopy(PAPER_AXES)
    base = _deep_merge(base, study.base)
    axes.update(copy.deepcopy(study.axes))

    allowed = allowed_axis_paths()
    for path, values in axes.items():
        require(path in allowed, f"axes.{path}", f"{path!r} is not a campaign spec field", ", ".join(allowed))
        require(isinstance(values, list) and 0 < len(values) <= MAX_AXIS_VALUES, f"axes.{path}",
                f"needs a list of 1 to {MAX_AXIS_VALUES} values", f"1 to {MAX_AXIS_VALUES} values")
    for a, b in itertools.permutations(axes, 2):
        require(not b.startswith(a + "."), f"axes.{b}", f"{b!r} lies inside axis {a!r}", "axes on disjoint fields")
    total = 1
    for values in axes.values():
        total *= len(values)
    require(total <= MAX_STUDY_CAMPAIGNS, "axes", f"the product of the axes has {total} campaigns",
            f"at most {MAX_STUDY_CAMPAIGNS}")
    require(isinstance(base, dict), "base", "must be an object (a partial campaign spec)", "SPEC §10 fields")

    paths = list(axes)
    campaigns = []
    for combo in itertools.product(*(axes[p] for p in paths)):
        spec_dict = copy.deepcopy(base)
        for path, value in zip(paths, combo):
            _set_path(spec_dict, path, value)
        try:
            spec = parse_spec(spec_dict)
        except ParameterError as err:
            raise ParameterError(_blame(err.field, paths, combo), err.message, err.allowed) from None
        campaigns.append(StudyCampaign(dict(zip(paths, combo)), spec))
    return Study(study, axes, base, campaigns)


def _blame(spec_field: str, paths: list[str], combo: tuple) -> str:
    """Name the axis value (or the base) that a spec refusal comes from."""
    for path, value in zip(paths, combo):
        if spec_field == path or spec_field.startswith(path + ".") or path.startswith(spec_field + "."):
            return f"axes.{path}={_value_words(value)}: {spec_field}"
    where = ", ".join(f"{p}={_value_words(v)}" for p, v in zip(paths, combo))
    return f"base.{spec_field}" + (f" (at {where})" if where else "")


def same_inputs_key(spec: CampaignSpec) -> str:
    """Digest of the spec without its sampling fields: campaigns with equal keys measure
    the same motion set, accelerator, environments and FIT scale."""
    canonical = {k: v for k, v in spec.canonical().items() if k not in SAMPLING_FIELDS}
    return hashlib.sha256(json.dumps(canonical, sort_keys=True).encode()).hexdigest()


def design_axes(study: Study) -> list[str]:
    """The study's axes that change the design, not how it is measured."""
    return [p for p in study.axes if p.split(".")[0] not in SAMPLING_FIELDS]


# ---------------------------------------------------------------------------------------
# Cost and admission (SPEC §13), through the cost model of ``cefsim.cost`` when present


@dataclass(frozen=True)
class CampaignCost:
    """What :func:`estimate_campaign` predicts: the fields of ``cefsim.cost.CostEstimate``
    a study reports, and the model that made them."""

    fault_sites: int
    phase1_rows: int
    fi_runs: int
    cpu_seconds: float
    peak_bytes: int
    stored_bytes: int
    dominant: str
    model: str

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def estimate_campaign(spec: CampaignSpec) -> CampaignCost:
    """The campaign's predicted cost (``cefsim.cost.estimate``)."""
    est = cost.estimate(spec)
    return CampaignCost(int(est.fault_sites), int(est.phase1_rows), int(est.fi_runs), float(est.cpu_seconds),
                        int(est.peak_bytes), int(est.stored_bytes), str(est.dominant), "cefsim.cost")


# Per-campaign budgets of a study are the deployment's campaign budgets (SPEC §13).
StudyBudgets = cost.Budgets


def _shared_inputs(spec: CampaignSpec) -> dict[str, tuple]:
    """The content a campaign shares with others, by what the service keys it on: the
    motion set (robot, motion set), the environments (and the grid they are on), the
    image and Phase 1 (and the accelerator variant). Steps and stored parts of one key
    are computed and stored once per study (``run_study``, the service's content keys)."""
    motion_set = (spec.robot, spec.motion_set.model_dump_json())
    phase1 = motion_set + (spec.accelerator_variant(),)
    environments = motion_set + (spec.environments.model_dump_json(),)
    return {"motion_set": motion_set, "swept_voxels": motion_set, "environments": environments,
            "obstacle_voxels": environments, "image": phase1, "phase1": phase1, "words": phase1,
            "phase1_rows": phase1}


def estimate_study(study: Study) -> dict[str, Any]:
    """Per unique campaign estimate (each as if alone) and the study's totals (JSON
    types), in which what campaigns share by content (motion sets, environments, images
    and Phase 1: :func:`_shared_inputs`) is counted once. ``total`` also gives the sums
    without sharing (``*_unshared``), the share of CPU the sharing saves, and the ideal
    wall time on N workers (CPU / N: a lower bound, steps assumed perfectly parallel)."""
    rows, cpu, stored, seen = [], 0.0, 0, set()
    fault_sites = phase1_rows = 0
    for c in study.unique:
        est = cost.estimate(c.spec)
        rows.append({"campaign": c.campaign_id, "axis_values": c.axis_values, **estimate_campaign(c.spec).as_dict()})
        shared = _shared_inputs(c.spec)
        for step, seconds in est.cpu_by_step:
            key = (step, shared[step]) if step in shared else None
            if key is None or key not in seen:
                cpu += seconds
                seen.add(key)
        for part, size in est.stored_by_part:
            key = ("stored", part, shared[part]) if part in shared else None
            if key is None or key not in seen:
                stored += size
                seen.add(key)
        if ("sites", shared["phase1"]) not in seen:
            seen.add(("sites", shared["phase1"]))
            fault_sites += int(est.fault_sites)
            phase1_rows += int(est.phase1_rows)
    unshared_cpu = sum(r["cpu_seconds"] for r in rows)
    total = {
        "fault_sites": fault_sites, "phase1_rows": phase1_rows, "fi_runs": sum(r["fi_runs"] for r in rows),
        "cpu_seconds": cpu, "stored_bytes": stored,
        "peak_bytes": max((r["peak_bytes"] for r in rows), default=0),
        "cpu_seconds_unshared": unshared_cpu, "stored_bytes_unshared": sum(r["stored_bytes"] for r in rows),
        "shared_cpu_fraction": 0.0 if not unshared_cpu else 1.0 - cpu / unshared_cpu,
        "ideal_wall_seconds": {str(n): cpu / n for n in (1, 2, 4, 16, 64)},
    }
    return {"campaigns": rows, "total": total}


def admit_study(study: Study, budgets: StudyBudgets) -> dict[str, Any]:
    """The study's estimate if every campaign is within the budgets; else
    ``ParameterError`` naming the first campaign over budget (by its axis values) and the
    dominant factor, its estimate and the budget. The whole study is admitted or refused."""
    estimate = estimate_study(study)
    for c in study.unique:
        where = ", ".join(f"{p}={_value_words(v)}" for p, v in c.axis_values.items()) or "the base spec"
        try:
            cost.admit(cost.estimate(c.spec), budgets)
        except ParameterError as err:
            raise ParameterError(err.field, f"campaign at {where}: {err.message}", err.allowed) from None
    return estimate
