"""accelerator_options.address_bits in the service: artifact keys follow it (A3 images and
Phase 1 results of different widths never share a key; the default keeps today's keys),
the API refuses bad widths with 422 naming the field, the catalog lists the range."""

import pytest

from cefsim.spec import parse_spec
from services.artifacts.keys import access_key, image_key, phase1_key


def test_keys_carry_the_address_width():
    ms_key = "m" * 64
    base = {"accelerator": "A3", "motion_set": {"poses": 64, "motions": 96, "grid": 16, "seed": 1}}
    default = parse_spec(base)
    given = parse_spec({**base, "accelerator_options": {"address_bits": 8}})
    wide = parse_spec({**base, "accelerator_options": {"address_bits": 12}})
    for key in (image_key, access_key, phase1_key):
        assert key(default, ms_key) == key(given, ms_key)
        assert key(default, ms_key) != key(wide, ms_key)
    assert image_key(default, ms_key) == f"image.v1/A3/{ms_key}"  # as before the option existed
    assert phase1_key(wide, ms_key) == f"phase1.v2/image.v1/A3-a12/{ms_key}"
    assert phase1_key(parse_spec({**base, "accelerator": "A3_scaled"}), ms_key) != phase1_key(default, ms_key)
    with pytest.raises(TypeError):
        phase1_key("A3", ms_key)  # the name alone cannot tell the widths apart


def test_api_refuses_bad_widths_and_the_catalog_lists_the_range(client):
    limits = client.get("/v1/catalog").json()["limits"]["address_bits"]
    assert limits == {"min": 8, "max": 16, "default": 8, "accelerators": ["A3", "A3_scaled"]}
    for accelerator, a, allowed in (("A2", 9, "8 (the default) for A2"), ("A3", 17, "<= 16"), ("A3_scaled", 7, ">= 8")):
        spec = {"accelerator": accelerator, "accelerator_options": {"address_bits": a}}
        response = client.post("/v1/campaigns", json=spec)
        assert response.status_code == 422, response.text
        detail = response.json()["detail"][0]
        assert detail["field"] == "accelerator_options.address_bits" and allowed in detail["allowed"]


def test_two_widths_on_one_motion_set_share_no_phase1_and_match_in_process(client, tmp_path):
    """A3 at a = 8 then at a = 9 on the same motion set (eager workers): the second
    computes its own image and Phase 1 instead of reusing the first's, and its
    report.json is the in-process one, byte for byte."""
    from cefsim.campaign import report_json_bytes
    from cefsim.local_executor import run_campaign

    base = {"robot": "jaco2", "accelerator": "A3", "motion_set": {"poses": 40, "motions": 48, "grid": 16, "seed": 61},
            "environments": {"densities": ["D2"], "count": 10, "seed": 2}}
    wide = {**base, "accelerator_options": {"address_bits": 9}}
    first = client.get(client.post("/v1/campaigns", json=base).headers["Location"]).json()
    second = client.get(client.post("/v1/campaigns", json=wide).headers["Location"]).json()
    assert first["status"] == second["status"] == "succeeded", (first, second)
    assert second["progress"]["phase1"]["reused"] is False
    report = client.get(f"/v1/campaigns/{second['id']}/files/report.json").content
    expected, _ = run_campaign(parse_spec(wide))
    assert report == report_json_bytes(expected)
    again = client.get(client.post("/v1/campaigns", json={**wide, "seed": 4}).headers["Location"]).json()
    assert again["progress"]["phase1"]["reused"] is True  # the same width does reuse it
