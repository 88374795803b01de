"""The error responses every operation declares in the OpenAPI, one shared model."""

from __future__ import annotations

from ..campaigns.schemas import ErrorBody

_WHY = {
    401: "missing, unknown or revoked API key (once keys exist)",
    403: "over the key's quota of stored bytes (CEF_MAX_STORED_BYTES_PER_KEY; delete finished campaigns) or of "
         "predicted CPU seconds in flight (CEF_MAX_CPU_SECONDS_PER_KEY)",
    404: "unknown campaign, study or robot (or another owner's), file or path",
    409: "the campaign is not in a state that allows this",
    413: "request body over CEF_MAX_BODY_BYTES",
    422: "invalid input, naming the field and the allowed range",
    429: "too many queued + running campaigns for this key (CEF_MAX_ACTIVE_CAMPAIGNS) or submissions in the last "
         "minute (CEF_MAX_SUBMISSIONS_PER_MINUTE)",
    500: "internal error (no details leave the server)",
    503: "database or broker unreachable, a placement map still being computed, or every upload check slot busy (see Retry-After)",
}


def errors(*codes: int) -> dict:
    return {code: {"model": ErrorBody, "description": _WHY[code]} for code in codes}


# Every authenticated operation on campaigns.
CAMPAIGN_ERRORS = errors(401, 404, 409, 413, 422, 500)
