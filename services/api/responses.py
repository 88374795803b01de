"""The error responses every operation declares in the OpenAPI, one shared model."""

from __future__ import annotations

from ..campaigns.schemas import ErrorBody

_WHY = {
    401: "missing, unknown or revoked API key (once keys exist)",
    403: "the key's campaigns store CEF_MAX_STORED_BYTES_PER_KEY or more; delete finished ones",
    404: "unknown campaign (or another owner's), file or path",
    409: "the campaign is not in a state that allows this",
    413: "request body over CEF_MAX_BODY_BYTES",
    422: "invalid input, naming the field and the allowed range",
    429: "too many queued + running campaigns for this key (CEF_MAX_ACTIVE_CAMPAIGNS)",
    500: "internal error (no details leave the server)",
    503: "database or broker unreachable",
}


def errors(*codes: int) -> dict:
    return {code: {"model": ErrorBody, "description": _WHY[code]} for code in codes}


# Every authenticated operation on campaigns.
CAMPAIGN_ERRORS = errors(401, 404, 409, 413, 422, 500)
