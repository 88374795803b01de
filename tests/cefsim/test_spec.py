"""CampaignSpec (SPEC §10): defaults, canonical form, and refusals that name field and range."""

import pytest

from cefsim.errors import ParameterError
from cefsim.spec import CampaignSpec, parse_spec


def test_defaults_are_the_papers():
    spec = parse_spec({})
    assert spec.canonical()["motion_set"] == {"poses": 16384, "motions": 32768, "grid": 32, "seed": 1}
    assert spec.canonical()["environments"]["count"] == 10000
    assert spec.density_labels() == ["D1", "D2", "D3", "D4"]
    assert (spec.confidence, spec.error_margin, spec.fit_raw, spec.M, spec.reuse_n) == (0.95, 0.025, 20.49, None, None)


def test_digest_is_stable_and_sensitive():
    a = parse_spec({"robot": "al5d"})
    assert a.digest() == parse_spec({"robot": "al5d", "seed": 3}).digest()
    assert a.digest() != parse_spec({"robot": "al5d", "seed": 4}).digest()


def test_custom_density_labels():
    spec = parse_spec({"environments": {"densities": [2.5, "D1", 3]}})
    assert spec.density_labels() == ["2.5", "D1", "3"]


@pytest.mark.parametrize(
    "data, field, words",
    [
        ({"robot": "r2d2"}, "robot", "jaco2"),
        ({"accelerator": "A5"}, "accelerator", "A3_scaled"),
        ({"mode": "random"}, "mode", "exhaustive"),
        ({"motion_set": {"grid": 12}}, "motion_set.grid", "power of two from 8 to 128"),
        ({"motion_set": {"grid": 256}}, "motion_set.grid", "<= 128"),
        ({"motion_set": {"poses": 0}}, "motion_set.poses", ">= 2"),
        ({"motion_set": {"poses": 4, "motions": 7}}, "motion_set.motions", "1 to 6"),
        ({"motion_set": {"seed": -1}}, "motion_set.seed", ">= 0"),
        ({"environments": {"densities": ["D9"]}}, "environments.densities", "D1, D2, D3, D4 or a percent"),
        ({"environments": {"densities": [99]}}, "environments.densities", "0.05 to 30"),
        ({"environments": {"densities": []}}, "environments.densities", None),
        ({"environments": {"count": 0}}, "environments.count", ">= 1"),
        ({"confidence": 1.0}, "confidence", "< 1"),
        ({"error_margin": 0}, "error_margin", "> 0"),
        ({"M": 0}, "M", ">= 1"),
        ({"colour": "red"}, "colour", "SPEC §10"),
    ],
)
def test_refusals_name_field_and_range(data, field, words):
    with pytest.raises(ParameterError) as err:
        parse_spec(data)
    assert err.value.field == field
    if words:
        assert words in str(err.value)


def test_spec_is_immutable():
    spec = CampaignSpec()
    with pytest.raises(Exception):
        spec.robot = "al5d"


# --- accelerator_options (SPEC §4, §10) ---------------------------------------------------


def test_accelerator_options_address_bits():
    from cefsim.spec import CampaignSpec

    wide = parse_spec({"accelerator": "A3", "accelerator_options": {"address_bits": 12}})
    assert wide.accelerator_options.address_bits == 12
    assert wide.canonical()["accelerator_options"] == {"address_bits": 12}
    assert parse_spec(wide.canonical()) == wide
    assert wide.accelerator_variant() == "A3-a12"
    # The default (given or not, any accelerator) keeps today's canonical form and digest.
    for accelerator in ("A2", "A3", "A3_scaled"):
        plain = parse_spec({"accelerator": accelerator})
        given = parse_spec({"accelerator": accelerator, "accelerator_options": {"address_bits": 8}})
        assert "accelerator_options" not in given.canonical() and given.digest() == plain.digest()
        assert given.accelerator_variant() == accelerator
    assert wide.digest() != parse_spec({"accelerator": "A3"}).digest()
    assert CampaignSpec().accelerator_options.address_bits == 8


@pytest.mark.parametrize(
    "options, accelerator, allowed",
    [
        ({"address_bits": 7}, "A3", ">= 8"),
        ({"address_bits": 17}, "A3_scaled", "<= 16"),
        ({"address_bits": 9}, "A2", "8 (the default) for A2"),
        ({"address_bits": 12}, "A4", "8 (the default) for A4"),
        ({"address_bits": "9"}, "A3", None),
        ({"address_bits": True}, "A3", None),
    ],
)
def test_accelerator_options_refusals_name_the_field(options, accelerator, allowed):
    with pytest.raises(ParameterError) as err:
        parse_spec({"accelerator": accelerator, "accelerator_options": options})
    assert err.value.field == "accelerator_options.address_bits"
    assert allowed is None or allowed in err.value.allowed


def test_accelerator_options_unknown_keys_are_refused():
    with pytest.raises(ParameterError) as err:
        parse_spec({"accelerator": "A3", "accelerator_options": {"address_bits": 9, "levels": 3}})
    assert err.value.field == "accelerator_options.levels"


# --- margin, max_rounds, max_fi_runs (SPEC §6, §10) -----------------------------------------


def test_margin_defaults_to_relative_with_round_caps():
    spec = parse_spec({})
    assert (spec.margin, spec.max_rounds, spec.max_fi_runs) == ("relative", 10, None)
    canon = spec.canonical()
    assert (canon["margin"], canon["max_rounds"], canon["max_fi_runs"]) == ("relative", 10, None)
    assert parse_spec(canon) == spec
    assert parse_spec({"margin": "absolute"}).digest() != spec.digest()
    assert parse_spec({"max_rounds": 3}).digest() != spec.digest()


def test_exhaustive_canonical_leaves_the_sampling_caps_out():
    # exhaustive measures everything: the caps do not apply, and its digest is that of before
    plain = parse_spec({"mode": "exhaustive"})
    capped = parse_spec({"mode": "exhaustive", "margin": "absolute", "max_rounds": 2, "max_fi_runs": 5})
    assert not {"margin", "max_rounds", "max_fi_runs"} & set(plain.canonical())
    assert capped.digest() == plain.digest()


@pytest.mark.parametrize(
    "data, field, words",
    [
        ({"margin": "percent"}, "margin", "'relative' or 'absolute'"),
        ({"max_rounds": 0}, "max_rounds", "1 to 100"),
        ({"max_rounds": 101}, "max_rounds", "1 to 100"),
        ({"max_rounds": 2.5}, "max_rounds", "1 to 100"),
        ({"max_fi_runs": 0}, "max_fi_runs", "1 to 10000000000000"),
        ({"max_fi_runs": 10**13 + 1}, "max_fi_runs", "1 to 10000000000000"),
    ],
)
def test_sampling_cap_refusals_name_field_and_whole_range(data, field, words):
    with pytest.raises(ParameterError) as err:
        parse_spec(data)
    assert err.value.field == field
    assert words in str(err.value)


@pytest.mark.parametrize("path", ["M", "reuse_n", "max_rounds", "max_fi_runs", "confidence", "motion_set.poses",
                                  "environments.count", "accelerator_options.address_bits"])
def test_booleans_are_not_numbers(path):
    """JSON true is not 1 (pydantic's lax mode would read it so): refused naming the field."""
    spec, *inner = path.split(".")
    body = {"robot": "jaco2", spec: {inner[0]: True} if inner else True}
    with pytest.raises(ParameterError) as refused:
        parse_spec(body)
    assert refused.value.field == path
