"""The fast Phase 1 engine equals the golden path (Algorithm 1) on real motions: small
motion sets of each built-in robot at G = 32 and G = 64, every accelerator (A3 with the
address width the set's largest motion needs: 9 to 11 bits at G = 64).

Per (robot, grid), two motions of a 16-motion set: the one with the smallest swept space
and the one with the largest. The golden path costs 1 ms to 2 s per bit here (it decodes
the whole motion and collision-checks every swept voxel: A2 at G = 64 compares ~10⁴
voxels with ~10³ boxes), so every bit of these motions does not fit a test (262,144 bits
per A4 motion at G = 64). Each motion gets a budget of golden calls from a rough cost
model of the golden path (:func:`golden_calls`); a motion whose every bit fits it is
checked on every bit, otherwise on a seeded draw from three groups:

- bits whose flip has an effect (Phase 1 rows), 45 % of the budget;
- bits the fast engine computes (A1, A2: all; A3: every bit of an entry the fault-free
  traversal reaches; A4: the bit of each swept voxel), 35 %;
- the bits it proves effect-free without computing (A3 unused entries, A4 empty
  voxels), 20 %.

``bench/phase1_golden.py`` checks every bit of these motions (hours at G = 64).
"""

from __future__ import annotations

import numpy as np
import pytest

from cefsim.accelerators import ACCELERATORS, accelerator_of, encode_image, get_accelerator, motion_slice
from cefsim.accelerators.octree import _encode
from cefsim.errors import ParameterError
from cefsim.grid import check_grid
from cefsim.motion_set import generate_motion_set
from cefsim.phase1 import fault_effects, golden_fault_effect, run_phase1

ROBOTS = ("jaco2", "puma761", "al5d")
POSES, MOTIONS, SEED = 12, 16, 3
BUDGET_MS = 1000.0  # golden time per motion, at the rates below (measured at load ~9)
MIN_CALLS = 6


@pytest.fixture(scope="module", params=[(r, g) for g in (32, 64) for r in ROBOTS], ids=lambda p: f"{p[0]}-G{p[1]}")
def real_set(request):
    robot, grid = request.param
    return generate_motion_set(robot, POSES, MOTIONS, grid, SEED)


def nodes_needed(ms) -> np.ndarray:
    """Octree nodes of each motion (no limit on the entries)."""
    return _encode(ms.swept_voxels, ms.swept_indptr, check_grid(ms.grid), 1)[1]


def address_bits_for(ms) -> int:
    return max(8, int(nodes_needed(ms).max() - 1).bit_length())


def golden_ms(name: str, voxels: int, words: int, grid: int) -> float:
    """Rough milliseconds of one golden call (fitted on this machine at load ~9)."""
    fixed = 1.0 + 3.0 * (grid / 32) ** 3  # masks and faces over the grid
    per_voxel = {"A1": 2.3e-3, "A2": 1.5e-4 * words, "A3": 5e-3, "A3_scaled": 5e-3, "A4": 1.2e-3}[name]
    return fixed + per_voxel * voxels


def golden_calls(name: str, voxels: int, words: int, grid: int) -> int:
    return max(MIN_CALLS, int(BUDGET_MS / golden_ms(name, voxels, words, grid)))


def chosen_sites(image, ms, phase1, motion: int, rng) -> np.ndarray:
    """Every bit of ``motion`` if they fit its budget, else the draw the module docstring
    describes (global ids)."""
    acc = accelerator_of(image)
    part = motion_slice(image, ms, motion, motion + 1)
    lo, hi = int(image.indptr[motion]) * image.word_bits, int(image.indptr[motion + 1]) * image.word_bits
    n = golden_calls(image.accelerator, part.voxels.size, part.words.size, image.grid)
    if hi - lo <= n:
        return np.arange(lo, hi)
    computed = acc.candidate_sites(part, acc.fault_context(part)) + part.site_offset
    rest = np.setdiff1d(np.arange(lo, hi), computed)
    rows = phase1.site[(phase1.site >= lo) & (phase1.site < hi)]

    def some(sites, k):
        k = max(1, int(k))
        return sites if sites.size <= k else rng.choice(sites, k, replace=False)

    return np.unique(np.concatenate([some(rows, 0.45 * n), some(computed, 0.35 * n), some(rest, 0.2 * n)]))


def assert_fast_equals_golden(image, ms, sites, phase1) -> None:
    """fault_effects and run_phase1 agree with golden_fault_effect on every listed site."""
    effects = fault_effects(image, ms, sites)
    assert np.array_equal(effects.site, np.unique(sites))
    motion, address, bit = image.locate(effects.site)
    row = np.searchsorted(phase1.site, effects.site)
    has_row = (row < phase1.site.size) & (phase1.site[np.minimum(row, phase1.site.size - 1)] == effects.site)
    for i in range(len(effects)):
        where = (int(motion[i]), int(address[i]), int(bit[i]))
        g = golden_fault_effect(image, ms, *where)
        assert np.array_equal(effects.critical(i), g.critical), where
        assert np.array_equal(effects.added(i), g.added), where
        assert (effects.cef[i], effects.cs_volume[i]) == (g.cef, g.cs_volume), where
        expected_row = (phase1.cef[row[i]], phase1.cs_volume[row[i]]) if has_row[i] else (0, 0)
        assert expected_row == (g.cef, g.cs_volume), where
        assert has_row[i] == (g.cef > 0 or g.cs_volume > 0), where


@pytest.mark.parametrize("name", ACCELERATORS)
def test_fast_equals_golden_on_real_motions(name, real_set):
    ms = real_set
    a = address_bits_for(ms) if name in ("A3", "A3_scaled") else None
    image = encode_image(name, ms, address_bits=a)
    phase1 = run_phase1(image, ms)
    assert phase1.fault_sites == image.fault_sites
    sizes = np.diff(ms.swept_indptr)
    rng = np.random.default_rng(np.random.SeedSequence([ms.grid, ROBOTS.index(ms.robot), ACCELERATORS.index(name)]))
    sites = np.concatenate([chosen_sites(image, ms, phase1, int(m), rng) for m in (sizes.argmin(), sizes.argmax())])
    assert_fast_equals_golden(image, ms, sites, phase1)


def test_a3_at_g64_needs_a_wider_address_and_works_with_it(tmp_path, capsys):
    """SPEC §4: a motion needing more than 2^a nodes is refused naming it and the width it
    needs; with that width (through the campaign spec) the image stores every motion."""
    from cefsim.campaign import prepare_image
    from cefsim.spec import parse_spec

    ms = generate_motion_set("jaco2", POSES, MOTIONS, 64, SEED)
    nodes = nodes_needed(ms)
    worst = int(np.flatnonzero(nodes > 256)[0])
    need = int(nodes[worst] - 1).bit_length()
    assert need > 8
    spec = {"robot": "jaco2", "accelerator": "A3", "motion_set": {"poses": POSES, "motions": MOTIONS, "grid": 64, "seed": SEED}}
    with pytest.raises(ParameterError, match=rf"motion {worst} needs {nodes[worst]} octree nodes.*width of {need} bits"):
        prepare_image(parse_spec(spec), ms)
    wide = address_bits_for(ms)
    image = prepare_image(parse_spec({**spec, "accelerator_options": {"address_bits": wide}}), ms)
    assert image.word_bits == 16 + wide and image.words.size == MOTIONS * 2**wide
    acc = get_accelerator("A3", wide)
    assert acc.bits_cdm(image) == 128 * 2**wide * (16 + wide)
    for m in (worst, int(nodes.argmax())):
        assert np.array_equal(acc.decode(image.motion_words(m), 64), ms.swept(m))

    # The same through `cefsim phase1 --address-bits`.
    from cefsim.accelerators import Image
    from cefsim.cli import main as cefsim_main

    ms.save(tmp_path / "ms.npz")
    run = ["-q", "phase1", "--motion-set", str(tmp_path / "ms.npz"), "--accelerator", "A3", "--out", str(tmp_path)]
    assert cefsim_main(run) == 2
    assert f"set accelerator_options.address_bits to {need}" in capsys.readouterr().err
    assert cefsim_main([*run, "--address-bits", str(wide)]) == 0
    assert Image.load(tmp_path / "image-A3.npz").word_bits == 16 + wide


def test_campaign_at_a_wider_address_reports_its_own_sizes():
    """A whole in-process campaign with A3 at a = 9: the report's spec, fault sites and
    |bits_CDM| follow a, and the bits export addresses all 2^a entries."""
    import io

    import pyarrow.parquet as pq

    from cefsim.campaign import bundle_files
    from cefsim.local_executor import run_campaign
    from cefsim.spec import parse_spec

    spec = parse_spec({"robot": "al5d", "accelerator": "A3", "accelerator_options": {"address_bits": 9},
                       "motion_set": {"poses": 24, "motions": 24, "grid": 16, "seed": 4},
                       "environments": {"densities": ["D2"], "count": 12, "seed": 2}})
    report, results = run_campaign(spec)
    assert report["spec"]["accelerator_options"] == {"address_bits": 9}
    assert report["fault_sites"] == 24 * 512 * 25 and report["bits_cdm"] == 128 * 512 * 25
    assert results.image.word_bits == 25
    bits = pq.read_table(io.BytesIO(bundle_files(results, report)["bits-A3.parquet"]))
    assert max(bits["bit"].to_pylist()) < 25 and max(bits["address"].to_pylist()) < 512
    assert 24 in bits["bit"].to_pylist()  # the ninth address bit is a fault site with an effect
