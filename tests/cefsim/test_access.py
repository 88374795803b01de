"""Access frequency on a density's environments and A3 CEF shares (SPEC §8)."""

from types import SimpleNamespace

import numpy as np
import pytest

from cefsim.accelerators import encode_image
from cefsim.accelerators.access import (
    cef_share_counts,
    environment_access_counts,
    merge_share_counts,
    node_cubes,
)
from cefsim.analysis import BitProbabilities, fit_reduction_curve, make_ordering, plan_phase2, protection_profile, run_phase2_shard
from cefsim.analysis.compare import compare_curves
from cefsim.environments import generate_environments
from cefsim.phase1 import run_phase1
from cefsim.synthetic import synthetic_motion_set


def _voxel(x, y, z, g=8):
    return x + g * y + g * g * z


def _one_motion(voxels, grid=8):
    v = np.sort(np.asarray(voxels, dtype=np.int32))
    return SimpleNamespace(grid=grid, n_motions=1, swept_indptr=np.array([0, v.size], dtype=np.int64), swept_voxels=v)


def _envs(*sets):
    sizes = [len(s) for s in sets]
    return SimpleNamespace(
        obstacle_indptr=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
        obstacle_voxels=np.concatenate([np.sort(np.asarray(s, dtype=np.int32)) for s in sets]),
    )


def test_a3_reads_follow_a_hand_traced_descent():
    # S_m = {(0,0,0)} on G = 8: root (cube 8) octant 0 partial → node 1 (cube 4 at 0)
    # octant 0 partial → node 2 (cube 2 at 0) octant 0 the occupied voxel, full flag only.
    image = encode_image("A3_scaled", _one_motion([_voxel(0, 0, 0)]))
    w = image.words.astype(np.int64)
    assert [int(w[0] & 0xFFFF), int(w[1] & 0xFFFF), int(w[2] & 0xFFFF)] == [1, 1, 2]
    assert not w[3:].any()
    envs = _envs(
        [_voxel(0, 0, 0)],  # root, node 1, node 2 (full voxel: collision)
        [_voxel(5, 5, 5)],  # root octant 7 empty: root only
        [_voxel(1, 1, 1)],  # root → node 1 (octant 0) → node 2, octant 7 empty
        [_voxel(2, 0, 0)],  # root → node 1, its octant 1 empty
        [_voxel(0, 0, 0), _voxel(2, 0, 0), _voxel(4, 4, 4)],  # 3 root, 2 node 1, 1 node 2
    )
    reads = environment_access_counts(image, envs)
    expected = np.zeros(image.words.size, dtype=np.int64)
    expected[:3] = [1 + 1 + 1 + 1 + 3, 1 + 0 + 1 + 1 + 2, 1 + 0 + 1 + 0 + 1]
    assert reads.tolist() == expected.tolist()


def test_a3_reads_of_a_full_octant_stop_at_the_root():
    # the whole low octant (cube 4 at 0) is full: no child, every voxel in it is answered at the root
    voxels = [_voxel(x, y, z) for x in range(4) for y in range(4) for z in range(4)]
    image = encode_image("A3_scaled", _one_motion(voxels))
    assert int(image.words[0]) & 0xFFFF == 2 and not image.words[1:].any()
    reads = environment_access_counts(image, _envs([_voxel(1, 2, 3), _voxel(7, 7, 7)], [_voxel(0, 0, 0)]))
    assert reads[0] == 3 and not reads[1:].any()


def test_registers_and_flat_octree_words_are_read_once_per_query():
    ms = synthetic_motion_set(3, 8, 2)
    envs = _envs([1, 2], [3], [7, 9, 11], [])
    for name in ("A1", "A2", "A4"):
        image = encode_image(name, ms)
        assert environment_access_counts(image, envs).tolist() == [4] * image.words.size
        assert environment_access_counts(image, envs, 1, 3).size == int(image.indptr[3] - image.indptr[1])


@pytest.fixture(scope="module")
def campaign():
    ms = synthetic_motion_set(16, 16, 7)
    envs = generate_environments("jaco2", 16, 4.0, 100, 2)
    out = {}
    for name in ("A1", "A2", "A3_scaled", "A4"):
        image = encode_image(name, ms)
        phase1 = run_phase1(image, ms)
        plan = plan_phase2("exhaustive", phase1, image, envs.n_environments, seed=3)
        counts = run_phase2_shard(plan, image, ms, envs, phase1=phase1)
        keep = counts.sdc > 0
        model = BitProbabilities(0.0, counts.site[keep], counts.sdc[keep] / envs.n_environments, image.fault_sites)
        out[name] = (image, phase1, model, environment_access_counts(image, envs))
    return out


def _curve(name, heuristic, campaign):
    image, phase1, model, access = campaign[name]
    ordering = make_ordering(heuristic, phase1=phase1, image=image, seed=3, access=access)
    return fit_reduction_curve(protection_profile(model, ordering, 1.0), ordering)


@pytest.mark.parametrize("name", ["A1", "A2", "A4"])
def test_access_frequency_ranks_like_uniform_where_reads_are_alike(name, campaign):
    _, _, _, access = campaign[name]
    assert np.unique(access).size == 1  # no word is read more than another
    out = compare_curves(_curve(name, "access_frequency", campaign), _curve(name, "uniform", campaign))
    assert out["mean"] is not None and 0.6 < out["mean"] < 1.6, out["mean"]


def test_access_frequency_differs_from_uniform_on_a3_scaled(campaign):
    image, _, _, access = campaign["A3_scaled"]
    per_motion = access.reshape(image.n_motions, -1)
    assert (per_motion[:, 0] > per_motion[:, 1:].max(axis=1)).all()  # the root is read most
    out = compare_curves(_curve("A3_scaled", "access_frequency", campaign), _curve("A3_scaled", "uniform", campaign))
    assert out["mean"] > 2.0, out["mean"]


def test_a3_cef_shares_over_all_and_used_entries_merge_by_shards():
    ms = synthetic_motion_set(10, 16, 1)
    image = encode_image("A3_scaled", ms)
    phase1 = run_phase1(image, ms)
    parts = [run_phase1(image, ms, 0, 4), run_phase1(image, ms, 4, 10)]
    whole = merge_share_counts([cef_share_counts(phase1, image)])
    merged = merge_share_counts([cef_share_counts(p, image) for p in parts])
    assert merged == whole
    used = node_cubes(image)[:, 3] > 0
    assert whole["entries_all"] == 10 * 256 and whole["entries_in_use"] == int(used.sum())
    assert whole["bits_in_use"] == int(used.sum()) * 24
    for t in (6, 10):
        n = int(np.count_nonzero(phase1.cef > t))
        assert whole["above"][t] == {"all": n, "in_use": n}  # an unused entry is never read: CEF 0
        assert whole["share"][t]["all"] == pytest.approx(n / (10 * 256 * 24))
        assert whole["share"][t]["in_use"] == pytest.approx(n / (int(used.sum()) * 24))
        assert whole["share"][t]["in_use"] > whole["share"][t]["all"]
