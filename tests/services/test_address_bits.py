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
    assert image_key(default, ms_key) == f"image/A3/{ms_key}"  # as before the option existed
    assert phase1_key(wide, ms_key) == f"phase1/A3-a12/{ms_key}"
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
