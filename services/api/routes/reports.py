"""Report slices of a finished campaign, read from its stored report.json, and the bundle files."""

from __future__ import annotations

import csv
import io
import json
from typing import Annotated, Literal

from fastapi import APIRouter, Header, Query, Request
from fastapi.responses import HTMLResponse, Response, StreamingResponse
from sqlalchemy.orm import Session

from cefsim.spec import HEURISTICS
from cefsim.spec import CampaignSpec

from ...campaigns import files as bundle_files
from ...campaigns import placement as placement_service
from ...campaigns import service as campaigns
from ...campaigns.models import Campaign
from ...config import get_settings
from ...worker.app import enqueue_placement
from .. import tenancy
from ..deps import CallerDep, CampaignDep, FinishedCampaignDep, SessionDep
from ..errors import ApiError
from ..headers import HEAD_SCOPE_KEY
from ..responses import CAMPAIGN_ERRORS as ERRORS

router = APIRouter(prefix="/campaigns/{campaign_id}", tags=["reports"])


def load_report(campaign: Campaign, db_session: Session) -> dict:
    stored = campaigns.get_file(db_session=db_session, campaign_id=campaign.id, name="report.json")
    if stored is None:
        raise ApiError(404, "campaign_id", "campaign has no report.json", None)
    return json.loads(bundle_files.read(stored))


def per_density(report: dict, key: str) -> dict:
    """``{density: report.densities.<density>.<key>}``."""
    return {label: entry.get(key) for label, entry in report["densities"].items()}


@router.get("/cef-groups", responses=ERRORS)
def cef_groups(campaign: FinishedCampaignDep, db_session: SessionDep) -> dict:
    """Per density: the CEF groups (cef, bits, sampled, p_sdc with its interval)."""
    report = load_report(campaign, db_session)
    return {"fault_sites": report.get("fault_sites"), "densities": per_density(report, "cef_groups")}


@router.get("/sdc", responses=ERRORS)
def sdc(campaign: FinishedCampaignDep, db_session: SessionDep) -> dict:
    """Per density: P(SDC_CDM) with its confidence interval and the FI runs spent."""
    report = load_report(campaign, db_session)
    return {
        "densities": {
            label: {"p_sdc": entry.get("p_sdc"), "fi_runs": entry.get("fi_runs")}
            for label, entry in report["densities"].items()
        }
    }


@router.get("/fit", responses=ERRORS)
def fit(campaign: FinishedCampaignDep, db_session: SessionDep) -> dict:
    """Per density: FIT_CDM (Eq. 2) with its interval."""
    report = load_report(campaign, db_session)
    return {"bits_cdm": report.get("bits_cdm"), "densities": per_density(report, "fit")}


@router.get("/sil", responses=ERRORS)
def sil(campaign: FinishedCampaignDep, db_session: SessionDep) -> dict:
    """Per density: the highest IEC 61508 SIL met (0 if none)."""
    report = load_report(campaign, db_session)
    return {"densities": per_density(report, "sil")}


@router.get("/mitigation", responses=ERRORS)
def mitigation(campaign: FinishedCampaignDep, db_session: SessionDep) -> dict:
    """Per density: the cheapest technique assignment per SIL target and its overheads."""
    report = load_report(campaign, db_session)
    return {"densities": per_density(report, "mitigation")}


@router.get("/report.html", response_model=None,
            responses={**ERRORS, 200: {"description": "report.html", "content": {"text/html": {"schema": {"type": "string"}}}}})
def report_html(campaign: FinishedCampaignDep, db_session: SessionDep) -> HTMLResponse:
    stored = campaigns.get_file(db_session=db_session, campaign_id=campaign.id, name="report.html")
    if stored is None:
        raise ApiError(404, "campaign_id", "campaign has no report.html", None)
    return HTMLResponse(bundle_files.read(stored))


@router.get("/files", responses=ERRORS)
def files(campaign: CampaignDep, db_session: SessionDep) -> dict:
    """Names of the SPEC §11 bundle files (empty until the campaign succeeded)."""
    return {"files": campaigns.file_names(db_session=db_session, campaign_id=campaign.id)}


@router.get("/files/{name}", responses=ERRORS)
def download(campaign: FinishedCampaignDep, name: str, db_session: SessionDep, caller: CallerDep,
             request: Request) -> StreamingResponse:
    """One bundle file, streamed (HEAD: its headers only). Only names of the bundle are served (no paths)."""
    try:
        stored = tenancy.resolve("file", name, db_session=db_session, caller=caller, campaign=campaign)
    except ApiError as missing:
        names = campaigns.file_names(db_session=db_session, campaign_id=campaign.id)
        raise ApiError(404, "name", f"{name!r} is not a file of this campaign", ", ".join(names)) from missing
    headers = {"Content-Length": str(stored.size), "Content-Disposition": f'attachment; filename="{stored.name}"'}
    body = iter(()) if request.scope.get(HEAD_SCOPE_KEY) else bundle_files.chunks(stored)  # HEAD reads nothing
    return StreamingResponse(body, media_type=stored.media_type, headers=headers)


@router.get("/placement", responses={**ERRORS, 200: {"content": {"application/json": {}, "text/csv": {}}},
                                     503: {"description": "a worker is still computing the map: ask again after Retry-After"}})
def placement(
    campaign: FinishedCampaignDep,
    db_session: SessionDep,
    budget: Annotated[float, Query(ge=0, description="fraction of bits if ≤ 1, else a whole number of bits",
                                   json_schema_extra={"anyOf": [{"type": "number", "maximum": 1},
                                                                {"type": "integer"}]})],
    heuristic: Annotated[str, Query(description="one of the report's heuristics (those of the campaign's "
                                                "accelerator), see GET /v1/catalog",
                                    json_schema_extra={"enum": list(HEURISTICS)})] = "cef",
    density: Annotated[str | None, Query(description="density label; default the spec's first")] = None,
    format: Annotated[Literal["json", "csv"] | None, Query(description="default from Accept")] = None,
    accept: Annotated[str | None, Header()] = None,
) -> Response:
    """The structures (motion, address) that go into protected memory for a budget, with the FIT left."""
    report = load_report(campaign, db_session)
    labels = list(report["densities"])
    label = density or labels[0]
    if label not in report["densities"]:
        raise ApiError(422, "density", f"{label!r} is not a density of this campaign", ", ".join(labels))
    heuristics = list(report["densities"][label]["mitigation"]["curves"])
    if heuristic not in heuristics:
        raise ApiError(422, "heuristic", f"{heuristic!r} is not available for {campaign.spec['accelerator']}", ", ".join(heuristics))
    if budget > 1 and not budget.is_integer():
        raise ApiError(422, "budget", f"{budget} is neither a fraction nor a whole number of bits", "0..1, or bits as an integer")
    if budget > 1 and budget > report["fault_sites"]:
        raise ApiError(422, "budget", f"{int(budget)} bits", f"0..{report['fault_sites']} bits")
    spec = CampaignSpec.model_validate(campaign.spec)
    amount = int(budget) if budget > 1 else float(budget)
    key = placement_service.key_of(spec, campaign.motion_set_key, label, heuristic, amount)
    try:
        result = placement_service.fetch(campaign.id, key, label, heuristic, amount, wait=get_settings().placement_wait,
                                         ask=enqueue_placement)
    except placement_service.PlacementFailed as failed:
        detail = failed.detail
        raise ApiError(detail["status"], detail["field"], detail["message"], detail["allowed"]) from None
    if result is None:
        raise ApiError(503, "placement", "a worker is still computing this placement map; ask again shortly",
                       "retry after the Retry-After seconds", headers={"Retry-After": "5"})
    if format == "csv" or (format is None and accept is not None and "text/csv" in accept):
        return Response(_csv(result), media_type="text/csv", headers={
            "Content-Disposition": f'attachment; filename="placement-{label}-{heuristic}.csv"',
            "X-Protected-Bits": str(result["protected_bits"]),
            "X-Fit-Left": repr(result["fit_left"]),
        })
    return Response(json.dumps(result), media_type="application/json")


def _csv(result: dict) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=["motion", "address", "bits", "fit"], lineterminator="\n")
    writer.writeheader()
    writer.writerows(result["rows"])
    return buf.getvalue()
