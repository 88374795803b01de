"""Property-based requests from the OpenAPI schema, authenticated with a key, every
schemathesis check on (no 5xx, declared status codes, headers and content types,
response schemas, schema-valid data accepted, schema-invalid data rejected, ...):

- per operation, positive and negative cases (10 of each);
- the stateful phase: sequences linked through the schema (a POSTed campaign's id
  into GET, cancel, DELETE, reports);
- undeclared methods answer 405 with an ``Allow`` header.

The whole run stays well under a minute. POST /campaigns runs with eager Celery off,
so an accepted spec is only queued (in the embedded broker, no worker) instead of run
inside the request; the key's active-campaign limit then answers 429, declared too.
"""

from __future__ import annotations

import time

import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode

from services.api.main import API_PREFIX

# derandomized: CI checks the same cases every run; depth and new cases belong to a bench run
SETTINGS = dict(deadline=None, suppress_health_check=list(HealthCheck), database=None, derandomize=True)

# The refusals JSON Schema cannot state, each depending on another field or on the
# campaign (field, words of the message): a density the robot's obstacles cannot reach on
# the spec's grid, more motions than the poses have pairs, a heuristic or density the
# campaign does not have, more bits than the campaign has. A schema-valid request refused
# with 422 for any other reason fails the run.
CROSS_FIELD_REFUSALS = (
    ("environments.densities", "cannot be reached by"),
    ("motion_set.motions", "pose pairs of"),
    ("heuristic", "is not available for"),
    ("density", "is not a density of this campaign"),
    ("budget", " bits"),
    ("campaigns", "queued or running"),  # a study adding more campaigns than CEF_MAX_ACTIVE_CAMPAIGNS
    ("accelerator_options.address_bits", "has no address width to set"),  # only A3 / A3_scaled have one
    # Admission (SPEC §13): a campaign's predicted cost against the deployment's budgets.
    ("peak_bytes", "exceeds the budget"), ("cpu_seconds", "exceeds the budget"), ("stored_bytes", "exceeds the budget"),  # a well-formed id of a robot this key never uploaded
)
# An upload's content (URDF, meshes, archive) is checked after parsing; no schema says
# what a valid robot file is, so POST /v1/robots may refuse schema-valid bodies with 422.
CONTENT_CHECKED = (("POST", "/v1/robots"),)


def _cross_field(response, case=None) -> bool:
    if response.status_code != 422:
        return False
    if case is not None and (case.method.upper(), case.path) in CONTENT_CHECKED:
        return True
    field = ((response.json().get("detail") or [{}])[0].get("field") or "")
    if case is not None and case.path == "/v1/studies" and field.split(".")[0] in ("base", "axes", "study"):
        return True  # a study's base and axes are campaign specs and paths, checked against SPEC §10
    detail = response.json().get("detail") or [{}]
    return any(detail[0].get("field") == field and words in (detail[0].get("message") or "")
               for field, words in CROSS_FIELD_REFUSALS)


def validate(case, response, headers) -> None:
    """Every schemathesis check; a positive case refused by a cross-field rule passes."""
    from schemathesis.core.failures import FailureGroup
    from schemathesis.openapi.checks import RejectedPositiveData

    if response.status_code == 503 and "retry-after" in {k.lower() for k in response.headers}:
        # A declared "not ready yet" (a placement map no worker has computed), not a failure.
        assert any(str(code) == "503" for code in case.operation.definition.raw.get("responses", {})), case.path
        return
    try:
        case.validate_response(response, headers=headers)
    except FailureGroup as group:
        if not (_cross_field(response, case) and all(isinstance(e, RejectedPositiveData) for e in group.exceptions)):
            raise


def _fuzz_key(name: str) -> str:
    from services.auth import service as keys
    from services.database import session_scope

    with session_scope() as db_session:
        return keys.create(db_session=db_session, name=name)[1]


class _NotEager:
    """Eager Celery off while fuzzing: accepted campaigns are queued, not run, and a new
    placement map is not waited for (no worker runs here: its 503 + Retry-After is the
    declared answer)."""

    def __enter__(self):
        from services.config import get_settings
        from services.worker.app import celery_app

        celery_app.conf.task_always_eager = False
        self.wait = get_settings().placement_wait
        get_settings().placement_wait = 0.0

    def __exit__(self, *exc):
        from services.config import get_settings
        from services.worker.app import celery_app

        celery_app.conf.task_always_eager = True
        get_settings().placement_wait = self.wait


def test_every_check_positive_and_negative(client, finished, unit_env):
    from services.api.main import app

    fuzz_key = _fuzz_key("fuzz")
    owner_headers = {"Authorization": f"Bearer {unit_env['key']}"}
    schema = schemathesis.openapi.from_asgi(f"{API_PREFIX}/openapi.json", app)
    # Unknown query parameters are ignored, as by most HTTP APIs (documented in
    # docs/DECISIONS.md); negative cases violate what the schema declares.
    schema.config.generation.update(allow_extra_parameters=False)
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 14
    began = time.monotonic()
    seen: dict[tuple[str, int], int] = {}
    with _NotEager():
        # All but one of the fuzz key's active campaigns queued up front, so the limit's
        # 429 is reached whatever schema-valid specs the generator draws (many are refused
        # by admission since the relative margin is modelled at its rounds' cap).
        from services.config import get_settings

        from .conftest import TINY_SPEC

        for _ in range(get_settings().max_active_campaigns - 1):
            queued = client.post("/v1/campaigns", json=TINY_SPEC, headers={"Authorization": f"Bearer {fuzz_key}"})
            assert queued.status_code == 202, queued.text
        for operation in operations:
            # Submissions use a key of their own (its active limit fills up); everything
            # else the owner of the finished campaign, so reports and files answer 200.
            writes = operation.method.upper() in ("POST", "DELETE")
            for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):

                @given(case=operation.as_strategy(generation_mode=mode))
                @settings(max_examples=10, **SETTINGS)
                def conforms(case):
                    if "campaign_id" in (case.path_parameters or {}) and not writes and mode is GenerationMode.POSITIVE:
                        case.path_parameters["campaign_id"] = finished["id"]  # also exercise a real campaign
                    headers = {"Authorization": f"Bearer {fuzz_key}"} if writes else owner_headers
                    response = case.call(headers=headers)
                    seen[(mode.value, response.status_code)] = seen.get((mode.value, response.status_code), 0) + 1
                    validate(case, response, headers)

                try:
                    conforms()
                except Unsatisfiable:
                    # Nothing of this operation can violate the schema (no parameters, no body).
                    assert mode is GenerationMode.NEGATIVE and not operation.path_parameters and not operation.body, operation
    assert time.monotonic() - began < 60
    print(seen)
    statuses = {code for _, code in seen}
    assert {200, 202, 404, 422, 429} <= statuses, seen
    assert seen.get(("negative", 422), 0) > 0, seen


def test_stateful_links(client, unit_env):
    """Sequences through the links schemathesis infers (POST's id into the campaign's
    operations), every check after each call."""
    from services.api.main import app

    headers = {"Authorization": f"Bearer {_fuzz_key('fuzz-stateful')}"}
    schema = schemathesis.openapi.from_asgi(f"{API_PREFIX}/openapi.json", app)
    schema.config.generation.update(allow_extra_parameters=False)  # ignored, as above
    linked = schema.operations_with_incoming_links()
    assert any("{campaign_id}" in label for label in linked), linked
    calls: list[tuple[str, int]] = []

    class Machine(schema.as_state_machine()):
        def setup(self):
            # Every scenario starts from the same state (no campaigns of this key), so
            # which links are live does not depend on earlier scenarios.
            for item in client.get("/v1/campaigns", headers=headers, params={"limit": 200}).json()["items"]:
                client.post(f"/v1/campaigns/{item['id']}/cancel", headers=headers)
                assert client.delete(f"/v1/campaigns/{item['id']}", headers=headers).status_code == 204

        def before_call(self, case):
            case.headers = {**(case.headers or {}), **headers}

        def get_call_kwargs(self, case):
            return {"headers": headers}

        def validate_response(self, response, case, **kwargs):
            validate(case, response, headers)

        def after_call(self, response, case):
            calls.append((f"{case.method} {case.path}", response.status_code))

    began = time.monotonic()
    with _NotEager():
        Machine.run(settings=settings(max_examples=25, stateful_step_count=6, phases=[Phase.generate], **SETTINGS))
    assert time.monotonic() - began < 60
    # Linked steps reached a campaign POSTed earlier in the same sequence.
    assert any(call.startswith("POST") and code == 202 for call, code in calls), calls
    assert any("{campaign_id}" in call and code in (200, 204, 409) for call, code in calls), calls


def test_undeclared_methods_answer_405_with_allow(client):
    from services.api.main import app

    schema = app.openapi()
    for path, item in schema["paths"].items():
        declared = {m.upper() for m in item}
        concrete = path.replace("{campaign_id}", "0" * 32).replace("{name}", "report.json")
        for method in {"PUT", "PATCH", "DELETE", "POST"} - declared:
            response = client.request(method, concrete)
            assert response.status_code == 405, (method, path, response.text)
            allowed = {m.strip() for m in response.headers["allow"].split(",")}
            assert allowed == declared | ({"HEAD"} if "GET" in declared else set()), (path, allowed)
            assert response.json()["detail"][0]["field"] == "path"


def test_unparseable_body_is_a_declared_422(client):
    response = client.post("/v1/campaigns", content=b"\xff\xfe{not json", headers={"content-type": "application/json"})
    assert response.status_code == 422
    assert response.json() == {"detail": [{"field": "body", "message": "could not be parsed",
                                           "allowed": "a JSON object (SPEC §10)"}]}


def test_grid_schema_is_the_powers_of_two(client):
    """The schema says exactly what the API accepts (83 was schema-valid and refused)."""
    from services.api.main import app

    grid = app.openapi()["components"]["schemas"]["MotionSetSpec"]["properties"]["grid"]
    assert grid["enum"] == [8, 16, 32, 64, 128]


def test_unauthenticated_responses_conform(client, finished):
    """Without a key every campaign operation answers a declared 401."""
    from services.api.main import app

    schema = schemathesis.openapi.from_asgi(f"{API_PREFIX}/openapi.json", app).include(path_regex="campaigns")
    for result in schema.get_all_operations():
        operation = result.ok()

        @given(case=operation.as_strategy())
        @settings(max_examples=3, **SETTINGS)
        def refused(case):
            response = case.call(headers={})
            case.validate_response(response, headers={}, excluded_checks=[_ignored_auth()])
            assert response.status_code in (401, 413, 422), response.text

        refused()


def _ignored_auth():
    from schemathesis.checks import CHECKS

    return CHECKS.get_one("ignored_auth")
