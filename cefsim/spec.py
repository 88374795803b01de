"""The campaign spec of SPEC §10, with every bound a user can hit.

``CampaignSpec.model_validate(dict)`` refuses unknown fields, out-of-range values and
impossible combinations; :func:`parse_spec` turns pydantic's errors into a
:class:`~cefsim.errors.ParameterError` that names the field and the allowed range, so
the CLI and the API report the same words.
"""

from __future__ import annotations

import hashlib
import json
import re
from typing import Annotated, Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator, model_validator

from .errors import ParameterError
from .grid import GRID_ALLOWED, MAX_GRID, MIN_GRID

ROBOT_NAMES = ("jaco2", "puma761", "al5d", "kuka_iiwa", "panda")
# A robot read from a URDF (SPEC §16): urdf- + 12 hex digits of its content's SHA-256.
ROBOT_ID_PATTERN = r"urdf-[0-9a-f]{12}"
ROBOT_ALLOWED = " | ".join(ROBOT_NAMES) + " | urdf-<12 hex digits> (an uploaded robot)"
ACCELERATOR_NAMES = ("A1", "A2", "A3", "A3_scaled", "A4")
DENSITY_PRESET_NAMES = ("D1", "D2", "D3", "D4")
DENSITY_PRESETS = {"D1": 1.0, "D2": 2.0, "D3": 3.0, "D4": 4.0}  # percent of the grid (SPEC §3)
MODES = ("cef-aware", "uniform", "exhaustive")
# Selective-mitigation rankings (SPEC §8); box_volume applies to A2 only.
HEURISTICS = ("cef", "cs_volume", "bit_position", "access_frequency", "box_volume", "uniform", "ideal")
M_POLICIES = ("per-group", "highest-cef")
MARGINS = ("relative", "absolute")

# Service-wide ceilings (paper scale fits with room to spare; beyond them a campaign
# would not fit one machine's memory).
MAX_POSES = 65_536
MAX_MOTIONS = 131_072
MAX_ENVIRONMENTS = 100_000
MAX_DENSITIES = 8
MAX_M = 10_000_000
MAX_ROUNDS = 100  # sequential Phase-2 rounds (SPEC §6), round 0 included
DEFAULT_MAX_ROUNDS = 10  # as cefsim.analysis.sequential.DEFAULT_MAX_ROUNDS
MAX_FI_RUNS = 10**13  # Phase-2 FI runs cap; paper-scale exhaustive is ~10^13
MAX_SEED = 2**32 - 1
MIN_DENSITY_PERCENT = 0.05
MAX_DENSITY_PERCENT = 30.0

# SPEC §4: A3's address width ``a`` (``2^a`` entries of ``16 + a`` bits per motion).
ADDRESS_BITS_ACCELERATORS = ("A3", "A3_scaled")
MIN_ADDRESS_BITS = 8
MAX_ADDRESS_BITS = 16
DEFAULT_ADDRESS_BITS = 8
ADDRESS_BITS_ALLOWED = f"an integer from {MIN_ADDRESS_BITS} to {MAX_ADDRESS_BITS}"

Seed = Annotated[int, Field(ge=0, le=MAX_SEED, description=f"integer from 0 to {MAX_SEED}")]


class _Refusal(ValueError):
    """A validator's refusal that carries the allowed range for :class:`ParameterError`."""

    def __init__(self, message: str, allowed: str, field: str | None = None):
        super().__init__(message)
        self.allowed = allowed
        self.field = field  # for refusals of a whole model, whose error has no location


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    @field_validator("*", mode="before")
    @classmethod
    def _no_booleans_as_numbers(cls, value: Any, info: ValidationInfo) -> Any:
        # Pydantic's lax mode reads true as 1; a spec's numbers are never booleans.
        if isinstance(value, bool):
            annotation = cls.model_fields[info.field_name].annotation
            if annotation is not bool and bool not in get_args(annotation):
                raise ValueError("a boolean is not allowed here")
        return value


class MotionSetSpec(_Strict):
    """How to build the motion set (SPEC §2)."""

    poses: int = Field(16_384, ge=2, le=MAX_POSES, description="poses sampled in C-space")
    motions: int = Field(32_768, ge=1, le=MAX_MOTIONS, description="edges between nearby poses")
    grid: int = Field(32, ge=MIN_GRID, le=MAX_GRID, description=f"voxels per axis, {GRID_ALLOWED}",
                      json_schema_extra={"enum": [2**k for k in range(MIN_GRID.bit_length() - 1, MAX_GRID.bit_length())]})
    seed: Seed = 1

    @field_validator("grid")
    @classmethod
    def _power_of_two(cls, value: int) -> int:
        if value & (value - 1):
            raise _Refusal(f"{value} is not a power of two", GRID_ALLOWED)
        return value

    @field_validator("motions")
    @classmethod
    def _enough_pose_pairs(cls, motions: int, info: ValidationInfo) -> int:
        poses = info.data.get("poses")
        if poses is not None and motions > poses * (poses - 1) // 2:
            pairs = poses * (poses - 1) // 2
            raise _Refusal(f"{motions} exceeds the {pairs} pose pairs of {poses} poses", f"1 to {pairs}")
        return motions


DENSITY_ALLOWED = f"D1, D2, D3, D4 or a percent from {MIN_DENSITY_PERCENT} to {MAX_DENSITY_PERCENT}"


class EnvironmentsSpec(_Strict):
    """Which obstacle environments Phase 2 uses (SPEC §3)."""

    densities: list[str | float] = Field(
        default_factory=lambda: list(DENSITY_PRESET_NAMES),
        min_length=1,
        max_length=MAX_DENSITIES,
        description=DENSITY_ALLOWED,
        # The JSON schema says what the validator below accepts (distinct labels: 5 and 5.0 are one).
        json_schema_extra={"uniqueItems": True, "items": {"anyOf": [
            {"type": "string", "enum": list(DENSITY_PRESET_NAMES)},
            {"type": "number", "minimum": MIN_DENSITY_PERCENT, "maximum": MAX_DENSITY_PERCENT},
        ]}},
    )
    count: int = Field(10_000, ge=1, le=MAX_ENVIRONMENTS, description="environments per density")
    seed: Seed = 2

    @field_validator("densities")
    @classmethod
    def _presets_or_percent(cls, values: list) -> list:
        for value in values:
            is_preset = isinstance(value, str) and value in DENSITY_PRESET_NAMES
            is_percent = isinstance(value, (int, float)) and not isinstance(value, bool) and (
                MIN_DENSITY_PERCENT <= value <= MAX_DENSITY_PERCENT
            )
            if not (is_preset or is_percent):
                raise _Refusal(f"{value!r} is not a density preset or percent", DENSITY_ALLOWED)
        labels = [density_label(v) for v in values]
        if len(set(labels)) != len(labels):
            raise _Refusal(f"densities must be distinct, got {labels}", "each density once")
        return values


class AcceleratorOptions(_Strict):
    """Options of the accelerator's design (SPEC §4)."""

    address_bits: int = Field(
        DEFAULT_ADDRESS_BITS,
        ge=MIN_ADDRESS_BITS,
        le=MAX_ADDRESS_BITS,
        strict=True,
        description=f"A3 / A3_scaled address width a: 2^a entries of 16 + a bits; {ADDRESS_BITS_ALLOWED}",
    )

    @field_validator("address_bits", mode="before")
    @classmethod
    def _whole_number(cls, value: Any) -> Any:
        # JSON has one number type: 9.0 is the integer 9 (as the OpenAPI's "integer" says);
        # booleans and strings still fail the strict check.
        if isinstance(value, float) and value.is_integer():
            return int(value)
        return value


FAULT_KINDS = ("single", "mcu")
MCU_DEFAULT_SIZES = {"1": 0.9, "2": 0.08, "3": 0.02}  # SPEC §15's example shares
SHARE_TOLERANCE = 1e-6  # |Σ shares − 1| allowed (decimal shares such as 0.9 + 0.08 + 0.02)
MAX_EVENT_SIZE = 8
MAX_INTERLEAVE = 16


def _single_only_schema(schema: dict) -> None:
    """What the OpenAPI offers for ``fault_model``: the default kind only. ``mcu`` (SPEC
    §15) is accepted and run too, but left out of the schema, whose fuzzing would take
    every schema-valid size map (shares need to sum to 1, which JSON Schema cannot say)
    for a valid campaign."""
    schema.clear()
    schema.update({"type": "object", "additionalProperties": False,
                   "properties": {"kind": {"type": "string", "enum": ["single"]}},
                   "description": "single bit flips; also accepted: {\"kind\": \"mcu\", \"sizes\": {\"1\": 0.9, ...}, "
                                  "\"interleave\": 1} (SPEC §15: shares summing to 1, sizes 1-8, interleave a power of two up to 16)"})


class FaultModelSpec(_Strict):
    """SPEC §15: single bit flips, or multi-cell upsets with size shares and interleave."""

    kind: Literal["single", "mcu"] = "single"
    sizes: dict[str, float] | None = Field(None, description="event size (1-8) -> share of events, summing to 1")
    interleave: int = Field(1, description="addresses per physical row, a power of two from 1 to 16")

    @field_validator("sizes")
    @classmethod
    def _shares(cls, sizes: dict | None) -> dict | None:
        if sizes is None:
            return None
        allowed = f"sizes 1 to {MAX_EVENT_SIZE} with shares >= 0 summing to 1 (within {SHARE_TOLERANCE:g})"
        if not sizes:
            raise _Refusal("no event sizes given", allowed)
        out = {}
        for key, share in sizes.items():
            if not (key.isdigit() and 1 <= int(key) <= MAX_EVENT_SIZE):
                raise _Refusal(f"event size {key!r} is outside 1-{MAX_EVENT_SIZE}", allowed)
            if not (0.0 <= share <= 1.0):
                raise _Refusal(f"share {share} of size {key} is outside [0, 1]", allowed)
            out[str(int(key))] = float(share)
        if len(out) != len(sizes):
            raise _Refusal("an event size is given twice", allowed)
        total = sum(out.values())
        if abs(total - 1.0) > SHARE_TOLERANCE:
            raise _Refusal(f"shares sum to {total:g}, not 1", allowed)
        return dict(sorted(out.items(), key=lambda kv: int(kv[0])))

    @field_validator("interleave")
    @classmethod
    def _power_of_two_interleave(cls, value: int) -> int:
        if not (1 <= value <= MAX_INTERLEAVE) or value & (value - 1):
            raise _Refusal(f"{value} is not a power of two up to {MAX_INTERLEAVE}", "1, 2, 4, 8 or 16")
        return value

    @model_validator(mode="after")
    def _sizes_need_mcu(self) -> "FaultModelSpec":
        if self.kind == "single" and (self.sizes is not None or self.interleave != 1):
            raise _Refusal("sizes and interleave need kind 'mcu'", "kind 'mcu', or 'single' without sizes and interleave")
        if self.kind == "mcu" and self.sizes is None:
            object.__setattr__(self, "sizes", dict(MCU_DEFAULT_SIZES))
        return self

    def shares(self) -> dict[int, float]:
        """``{size: share}`` of the sizes with a non-zero share (``{1: 1.0}`` for single)."""
        if self.kind == "single":
            return {1: 1.0}
        return {int(k): v for k, v in self.sizes.items() if v > 0}


class CampaignSpec(_Strict):
    """A whole campaign (SPEC §10). Defaults are the paper's."""

    robot: str = Field("jaco2", max_length=64, description=ROBOT_ALLOWED,
                       json_schema_extra={"pattern": "^(" + "|".join(ROBOT_NAMES) + "|" + ROBOT_ID_PATTERN + ")$"})
    accelerator: Literal["A1", "A2", "A3", "A3_scaled", "A4"] = "A2"
    motion_set: MotionSetSpec = Field(default_factory=MotionSetSpec)
    environments: EnvironmentsSpec = Field(default_factory=EnvironmentsSpec)
    mode: Literal["cef-aware", "uniform", "exhaustive"] = "cef-aware"
    confidence: float = Field(0.95, gt=0.5, lt=1.0, description="confidence level, 0.5 < c < 1")
    error_margin: float = Field(0.025, gt=0.0, lt=0.5, description="error margin, 0 < e < 0.5")
    M: int | None = Field(None, ge=1, le=MAX_M, description="bits sampled per CEF group; null = Leveugle")
    m_policy: Literal["per-group", "highest-cef"] = Field(
        "per-group", description="per-group Leveugle M, or the paper's single M from the highest-CEF group"
    )
    expected_p: float | None = Field(
        None, gt=0.0, lt=1.0, description="pilot estimate of the SDC-C proportion; null = 0.5"
    )
    margin: Literal["relative", "absolute"] = Field(
        "relative",
        description="error_margin relative to the estimate (the paper's 2.5 % error; sampled in rounds) "
        "or absolute (SPEC §6)",
    )
    max_rounds: int = Field(
        DEFAULT_MAX_ROUNDS, ge=1, le=MAX_ROUNDS,
        description=f"Phase-2 sampling rounds at most, the first included (1 = one plan); 1 to {MAX_ROUNDS}",
    )
    max_fi_runs: int | None = Field(
        None, ge=1, le=MAX_FI_RUNS,
        description=f"Phase-2 FI runs at most per density; null = no cap; 1 to {MAX_FI_RUNS}",
    )
    fit_raw: float = Field(20.49, gt=0.0, le=1e6, description="raw FIT per Mb")
    reuse_n: int | None = Field(None, ge=1, le=10**9, description="executions per reload; null = accelerator default")
    accelerator_options: AcceleratorOptions = Field(
        default_factory=AcceleratorOptions, description="design options of the accelerator (SPEC §4)"
    )
    fault_model: FaultModelSpec = Field(default_factory=FaultModelSpec, json_schema_extra=_single_only_schema)
    seed: Seed = 3

    @model_validator(mode="after")
    def _options_apply(self) -> "CampaignSpec":
        a = self.accelerator_options.address_bits
        if a != DEFAULT_ADDRESS_BITS and self.accelerator not in ADDRESS_BITS_ACCELERATORS:
            raise _Refusal(
                f"{self.accelerator} has no address width to set (got {a})",
                f"{DEFAULT_ADDRESS_BITS} (the default) for {self.accelerator}; "
                f"{ADDRESS_BITS_ALLOWED} for {' and '.join(ADDRESS_BITS_ACCELERATORS)}",
                field="accelerator_options.address_bits",
            )
        return self

    @field_validator("robot")
    @classmethod
    def _known_robot(cls, value: str) -> str:
        if value not in ROBOT_NAMES and re.fullmatch(ROBOT_ID_PATTERN, value) is None:
            raise _Refusal(f"unknown robot {value!r}", ROBOT_ALLOWED)
        return value

    def canonical(self) -> dict[str, Any]:
        """The spec with defaults filled in, as plain JSON types (report.json ``spec``).

        ``accelerator_options`` appears only when it differs from the default, and so does
        ``fault_model`` (single bit flips), so every spec written before those options existed
        keeps its canonical form, digest and report bytes. The sampling caps (``margin``,
        ``max_rounds``, ``max_fi_runs``) do not apply to exhaustive campaigns and are left
        out of theirs (their results and digests are those of before the fields existed);
        cef-aware and uniform specs carry them, defaults filled in (the default relative
        margin changed their results, so their digests change with them)."""
        exclude = set()
        if self.accelerator_options == AcceleratorOptions():
            exclude.add("accelerator_options")
        if self.fault_model.kind == "single":
            exclude.add("fault_model")
        if self.mode == "exhaustive":
            exclude |= {"margin", "max_rounds", "max_fi_runs"}
        return json.loads(self.model_dump_json(exclude=exclude or None))

    def accelerator_variant(self) -> str:
        """The accelerator with its design options, as artifact keys use it: ``"A3"`` at
        the default address width, ``"A3-a12"`` at ``address_bits = 12``. Images and
        Phase 1 results of different widths never share a key."""
        a = self.accelerator_options.address_bits
        return self.accelerator if a == DEFAULT_ADDRESS_BITS else f"{self.accelerator}-a{a}"

    def density_labels(self) -> list[str]:
        return [density_label(v) for v in self.environments.densities]

    def digest(self) -> str:
        """SHA-256 of the canonical spec: equal specs, equal digests."""
        return hashlib.sha256(json.dumps(self.canonical(), sort_keys=True).encode()).hexdigest()


def density_label(value: str | float) -> str:
    """``"D2"`` stays ``"D2"``; a percent such as ``2.5`` becomes ``"2.5"`` (file-name safe)."""
    if isinstance(value, str):
        return value
    return f"{float(value):g}"


# Fields whose refusal names the whole allowed range (not only the bound crossed).
WHOLE_RANGES = {
    "max_rounds": f"an integer from 1 to {MAX_ROUNDS}",
    "max_fi_runs": f"an integer from 1 to {MAX_FI_RUNS}, or null (no cap)",
    "margin": "'relative' or 'absolute'",
}


def _field_path(loc: tuple) -> str:
    return ".".join(str(p) for p in loc if not (isinstance(p, str) and p.startswith("function-")))


def parse_spec(data: Any) -> CampaignSpec:
    """Validate a spec dict, raising :class:`ParameterError` for the first problem found."""
    try:
        return CampaignSpec.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        message = first["msg"].removeprefix("Value error, ")
        refusal = (first.get("ctx") or {}).get("error")
        field = getattr(refusal, "field", None) or _field_path(first["loc"]) or "spec"
        raise ParameterError(field, message, WHOLE_RANGES.get(field) or _allowed(first)) from None


def _allowed(error: dict) -> str | None:
    ctx = error.get("ctx") or {}
    kind = error.get("type", "")
    if isinstance(ctx.get("error"), _Refusal):
        return ctx["error"].allowed
    if kind == "extra_forbidden":
        return "fields of SPEC §10 only"
    if kind == "literal_error":
        return ctx.get("expected")
    bounds = {k: ctx[k] for k in ("ge", "gt", "le", "lt") if k in ctx}
    if bounds:
        words = {"ge": ">=", "gt": ">", "le": "<=", "lt": "<"}
        return " and ".join(f"{words[k]} {v}" for k, v in bounds.items())
    return None
