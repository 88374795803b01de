"""Property-based requests from the OpenAPI schema, authenticated with a key: no 5xx,
every status code declared, every response matching its declared schema.

Bounded: ~25 examples per operation, the whole run well under a minute. POST /campaigns
is included with eager Celery off, so an accepted spec is only queued (in the embedded
broker, no worker) instead of run inside the request; the key's active-campaign limit
then answers 429, which is declared too.
"""

from __future__ import annotations

import time

import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import (
    content_type_conformance,
    not_a_server_error,
    response_schema_conformance,
    status_code_conformance,
)

CHECKS = [not_a_server_error, status_code_conformance, response_schema_conformance, content_type_conformance]


def test_schema_conformance_and_no_server_errors(client, finished, unit_env):
    from services.api.main import app
    from services.auth import service as keys
    from services.database import session_scope
    from services.worker.app import celery_app

    with session_scope() as db_session:
        fuzz_key = keys.create(db_session=db_session, name="fuzz")[1]
    owner_headers = {"Authorization": f"Bearer {unit_env['key']}"}
    schema = schemathesis.openapi.from_asgi("/v1/openapi.json", app)
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 13
    began = time.monotonic()
    seen: dict[int, int] = {}
    celery_app.conf.task_always_eager = False
    try:
        for operation in operations:
            submit = operation.method.upper() == "POST" and operation.path == "/v1/campaigns"

            @given(case=operation.as_strategy())
            @settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck), database=None)
            def conforms(case):
                if "campaign_id" in (case.path_parameters or {}):
                    case.path_parameters["campaign_id"] = finished["id"]  # also exercise a real campaign
                headers = {"Authorization": f"Bearer {fuzz_key}"} if submit else owner_headers
                response = case.call(headers=headers)
                seen[response.status_code] = seen.get(response.status_code, 0) + 1
                case.validate_response(response, checks=CHECKS)

            conforms()
    finally:
        celery_app.conf.task_always_eager = True
    assert time.monotonic() - began < 60
    print(seen)
    assert {200, 202, 404, 422, 429} <= set(seen), seen


def test_unauthenticated_responses_conform(client, finished):
    """Without a key every campaign operation answers a declared 401."""
    from services.api.main import app

    schema = schemathesis.openapi.from_asgi("/v1/openapi.json", app).include(path_regex="campaigns")
    for result in schema.get_all_operations():
        operation = result.ok()

        @given(case=operation.as_strategy())
        @settings(max_examples=3, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def refused(case):
            response = case.call(headers={})
            case.validate_response(response, checks=CHECKS)
            assert response.status_code in (401, 413, 422), response.text

        refused()
