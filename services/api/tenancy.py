"""Ownership in one place: every id a request names — a campaign, a study, a robot, a
bundle file, in the path or inside a spec — is resolved here, through the caller's
tenancy (docs/threat-model.md).

``resolve(kind, ident, db_session=, caller=)`` returns the caller's row or raises 404
naming the id's field; another key's row is indistinguishable from one that does not
exist. Routes take the rows as dependencies (``deps.CampaignDep``, ``deps.StudyDep``,
``deps.RobotDep``); submissions (campaigns, studies, dry runs) resolve their specs'
robots with :func:`require_robot` before cefsim may load one, so cefsim's process-wide
robot cache is never what decides whether a key may use a robot.
"""

from __future__ import annotations

from typing import Literal

from sqlalchemy.orm import Session

from ..auth.models import ApiKey
from ..campaigns import service as campaigns
from .errors import ApiError

Kind = Literal["campaign", "study", "robot", "file"]

# Path parameters that name a tenant's record, by kind (tests/services/test_tenancy.py
# walks every route with one of these; a route with another path parameter fails it).
ID_PARAMS: dict[str, Kind] = {"campaign_id": "campaign", "study_id": "study", "robot_id": "robot", "name": "file"}

_WHERE = {"campaign": ("campaign_id", "ids from GET /v1/campaigns"),
          "study": ("study_id", "ids from GET /v1/studies"),
          "robot": ("robot_id", "a built-in robot or an id from GET /v1/robots"),
          "file": ("name", "names from GET /v1/campaigns/{id}/files")}


def owner_filter(caller: ApiKey | None):
    """What a caller may see: its own records, or everything while auth is off."""
    return campaigns.ANY if caller is None else caller.id


def owner_id(caller: ApiKey | None) -> int | None:
    """The owner a caller's new records get (None while auth is off)."""
    return None if caller is None else caller.id


def not_found(kind: Kind, ident: str, field: str | None = None) -> ApiError:
    name, allowed = _WHERE[kind]
    return ApiError(404, field or name, f"no {kind} {ident}", allowed)


def resolve(kind: Kind, ident: str, *, db_session: Session, caller: ApiKey | None, campaign=None, field: str | None = None):
    """The caller's ``kind`` named ``ident``, or 404. ``robot``: None for a built-in
    name, else the caller's upload row. ``file``: a bundle file of ``campaign`` (itself
    resolved through this function first)."""
    owner = owner_filter(caller)
    found = None
    if kind == "campaign":
        found = campaigns.get(db_session=db_session, campaign_id=ident, owner_id=owner)
    elif kind == "study":
        from ..studies import service as studies

        found = studies.get(db_session=db_session, study_id=ident, owner_id=owner)
    elif kind == "robot":
        from cefsim.spec import ROBOT_NAMES

        from ..robots import service as robots

        if ident in ROBOT_NAMES:
            return None
        found = robots.get(db_session=db_session, robot_id=ident, owner_id=owner)
    elif kind == "file":
        if campaign is None or resolve("campaign", campaign.id, db_session=db_session, caller=caller) is None:
            raise not_found("campaign", getattr(campaign, "id", "?"))
        found = campaigns.get_file(db_session=db_session, campaign_id=campaign.id, name=ident)
    else:  # pragma: no cover - a programming error
        raise ValueError(kind)
    if found is None:
        raise not_found(kind, ident, field)
    return found


def require_robot(robot: str, *, db_session: Session, caller: ApiKey | None, field: str = "robot") -> dict | None:
    """A spec's robot must be a built-in or one of the caller's uploads (404 naming
    ``field`` otherwise, before cefsim may load it from any cache). For an upload, the
    service's resolver is installed so cefsim fetches its geometry from the database, and
    the upload's derived facts stored at upload (``cefsim.reachability.robot_facts``:
    reachable densities per grid, the base's share) are returned; None for a built-in.
    Admission reads them: nothing is parsed, swept or generated in the API's process."""
    row = resolve("robot", robot, db_session=db_session, caller=caller, field=field)
    if row is None:
        return None
    from ..robots import service as robots

    robots.install()
    return robots.facts(db_session=db_session, row=row)
