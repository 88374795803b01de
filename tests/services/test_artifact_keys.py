"""Artifact keys follow the accelerator's design options: A3 images and Phase 1 results
of different address widths never share a key; the default keeps today's keys."""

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
