"""Property-based requests from the OpenAPI schema: bad input never gets a 5xx.

POST /campaigns is left out: with eager Celery every valid spec the generator finds
would run a campaign inside the request (its validation is covered in test_api.py).
"""

from __future__ import annotations

import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error


def test_no_server_errors(client, finished):
    from services.api.main import app

    schema = schemathesis.openapi.from_asgi("/v1/openapi.json", app).exclude(method="POST", path="/v1/campaigns")
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 12
    for operation in operations:

        @given(case=operation.as_strategy())
        @settings(max_examples=20, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def no_5xx(case):
            if "campaign_id" in (case.path_parameters or {}):
                case.path_parameters["campaign_id"] = finished["id"]  # also exercise a real campaign
            case.call_and_validate(checks=[not_a_server_error])

        no_5xx()
