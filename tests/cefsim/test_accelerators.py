"""CDM models: word formats (SPEC §4), round trips, decoding faulty words, images."""

from types import SimpleNamespace

import numpy as np
import pytest

from cefsim.accelerators import ACCELERATORS, Image, encode_image, get_accelerator
from cefsim.errors import ParameterError
from cefsim.synthetic import synthetic_motion_set


def one_motion(voxels, grid=8):
    voxels = np.asarray(sorted(voxels), dtype=np.int32)
    return SimpleNamespace(grid=grid, reach_m=0.9, n_motions=1, swept_indptr=np.array([0, voxels.size]), swept_voxels=voxels)


def swept(ms, m):
    return ms.swept_voxels[ms.swept_indptr[m] : ms.swept_indptr[m + 1]]


@pytest.mark.parametrize("grid", [8, 16, 32])
@pytest.mark.parametrize("name", ACCELERATORS)
def test_decode_encode_round_trip_and_cdm_agree(name, grid):
    ms = synthetic_motion_set(20, grid, seed=11)
    acc = get_accelerator(name)
    image = encode_image(name, ms)
    everywhere = np.arange(grid**3)
    for m in range(ms.n_motions):
        words = image.motion_words(m)
        assert np.array_equal(acc.decode(words, grid), swept(ms, m))
        assert np.array_equal(np.flatnonzero(acc.collision_vector(words, grid, everywhere)), swept(ms, m))
        assert np.array_equal(acc.encode(swept(ms, m), grid), words)


@pytest.mark.parametrize("name", ACCELERATORS)
def test_decode_of_faulty_words_is_what_the_cdm_detects(name):
    """decode() and the collision hardware agree on any words, bit flips included."""
    grid = 16
    ms = synthetic_motion_set(30, grid, seed=5)
    acc = get_accelerator(name)
    image = encode_image(name, ms)
    rng = np.random.default_rng(0)
    everywhere = np.arange(grid**3)
    for m in range(ms.n_motions):
        words = image.motion_words(m).copy()
        for _ in range(3):
            words[rng.integers(words.size)] ^= np.uint64(1) << np.uint64(rng.integers(image.word_bits))
        assert np.array_equal(acc.decode(words, grid), np.flatnonzero(acc.collision_vector(words, grid, everywhere)))


def test_a1_word_is_the_linear_index():
    x, y, z = 3, 5, 6
    words = get_accelerator("A1").encode(np.array([x + 8 * y + 64 * z]), 8)
    assert words.tolist() == [x | y << 3 | z << 6]


def test_a4_bit_i_of_word_w_is_voxel_64w_plus_i():
    words = get_accelerator("A4").encode(np.array([0, 70, 511]), 8)
    assert words.size == 8
    assert words[0] == 1 and words[1] == 1 << 6 and words[7] == np.uint64(1) << np.uint64(63)


def test_a2_decomposition_of_an_l_shape():
    """(0,0,0),(1,0,0),(0,1,0): the seed grows along +x first (tie, face order), the
    second box is seeded at (0,1,0) and grows over the covered (0,0,0)."""
    words = get_accelerator("A2").encode(np.array([0, 1, 8]), 8)
    k = 3
    assert words.tolist() == [1 << 3 * k, 1 << 4 * k]  # (0,0,0)-(1,0,0), (0,0,0)-(0,1,0)


def test_a2_boxes_lie_inside_cover_and_are_maximal():
    grid = 32
    ms = synthetic_motion_set(40, grid, seed=3)
    acc = get_accelerator("A2")
    image = encode_image("A2", ms)
    for m in range(ms.n_motions):
        inside = np.zeros((grid + 2,) * 3, dtype=bool)  # padded so a face beyond the grid is "outside"
        s = swept(ms, m)
        inside[s // grid**2 + 1, s // grid % grid + 1, s % grid + 1] = True
        for x1, y1, z1, x2, y2, z2 in acc.boxes(image.motion_words(m), grid):
            assert inside[z1 + 1 : z2 + 2, y1 + 1 : y2 + 2, x1 + 1 : x2 + 2].all()
            layers = [
                inside[z1 + 1 : z2 + 2, y1 + 1 : y2 + 2, x1], inside[z1 + 1 : z2 + 2, y1 + 1 : y2 + 2, x2 + 2],
                inside[z1 + 1 : z2 + 2, y1, x1 + 1 : x2 + 2], inside[z1 + 1 : z2 + 2, y2 + 2, x1 + 1 : x2 + 2],
                inside[z1, y1 + 1 : y2 + 2, x1 + 1 : x2 + 2], inside[z2 + 2, y1 + 1 : y2 + 2, x1 + 1 : x2 + 2],
            ]  # fmt: skip
            assert not any(layer.all() for layer in layers)


def test_a2_box_with_min_above_max_covers_nothing():
    acc = get_accelerator("A2")
    k = 3
    box = np.array([2 | 7 << 3 * k | 7 << 4 * k | 7 << 5 * k], dtype=np.uint64)  # (2,0,0)-(7,7,7)
    assert acc.decode(box, 8).size == 6 * 8 * 8
    inverted = np.array([5 | 4 << 3 * k | 7 << 4 * k | 7 << 5 * k], dtype=np.uint64)  # x1 = 5 > x2 = 4
    assert acc.decode(inverted, 8).size == 0
    assert not acc.collision_vector(inverted, 8, np.arange(512)).any()


def test_a3_octree_layout():
    """S = [0,2)³ ∪ {(2,0,0)} at G = 8: root → node 1 (cube [0,4)³) → node 2 (cube at (2,0,0))."""
    s = [x + 8 * y + 64 * z for x in range(2) for y in range(2) for z in range(2)] + [2]
    words = get_accelerator("A3").encode(np.array(sorted(s)), 8)
    assert words.size == 256 and not words[3:].any()
    assert words[0] == 0b01 | 1 << 16  # octant 0 partial, next_addr 1
    assert words[1] == 0b10 | 0b01 << 2 | 2 << 16  # octant 0 full, octant 1 partial, next_addr 2
    assert words[2] == 0b10  # voxel (2,0,0) full, no children → next_addr 0


def test_a3_decode_redirects_children_modulo_entries_and_stops():
    """A faulty pointer may loop back to the root: descent still ends at voxel size."""
    acc = get_accelerator("A3")
    words = np.zeros(256, dtype=np.uint64)
    words[0] = 0b01 | 0 << 16  # octant 0 partial, child at (0 + 0) mod 256 = the root itself
    decoded = acc.decode(words, 8)
    assert decoded.tolist() == [0]  # (0,0,0): root, root, root, then a one-voxel partial octant
    # Octants 0 and 1 partial: children at 255 (unused, empty) and (255 + 1) mod 256 = the root,
    # so the root repeats in ever smaller cubes along +x until one-voxel octants: (6,0,0), (7,0,0).
    words[0] = 0b01 | 0b01 << 2 | 255 << 16
    assert acc.decode(words, 8).tolist() == [6, 7]
    assert acc.collision_vector(words, 8, np.array([4, 6, 7])).tolist() == [False, True, True]


def test_a3_refuses_a_motion_needing_more_than_2a_nodes():
    grid = 32
    lattice = np.array([x + grid * y + grid * grid * z for z in range(0, 32, 4) for y in range(0, 32, 4) for x in range(0, 32, 4)])
    ms = SimpleNamespace(
        grid=grid, reach_m=0.9, n_motions=2,
        swept_indptr=np.array([0, 1, 1 + lattice.size]), swept_voxels=np.concatenate([[0], lattice]).astype(np.int32),
    )  # fmt: skip
    # 1 root + 8 + 64 + 512 cubes of side 16, 8, 4 + 512 of side 2 = 1097 nodes → 11 address bits
    with pytest.raises(ParameterError, match=r"motion 1 needs 1097 octree nodes.*address width of 11 bits"):
        encode_image("A3", ms)


@pytest.mark.parametrize("name", ACCELERATORS)
def test_reads_per_query(name):
    ms = synthetic_motion_set(4, 16, seed=1)
    acc = get_accelerator(name)
    image = encode_image(name, ms)
    words, obstacles = image.motion_words(2), swept(ms, 2)
    reads = np.zeros(words.size, dtype=np.int64)
    assert acc.query(words, 16, obstacles, reads)
    if name in ("A1", "A2"):
        assert (reads == 1).all()
    elif name == "A4":
        assert np.array_equal(np.flatnonzero(reads), np.unique(obstacles >> 6)) and reads.max() == 1
    else:
        assert reads[0] == obstacles.size and reads.sum() > obstacles.size


def test_constants_and_bits_cdm():
    ms = synthetic_motion_set(8, 32, seed=0)
    expect = {"A1": (15, 3600, (0.5, 0.3)), "A2": (30, 3600, (0.5, 0.3)), "A3": (24, 1, (0.4, 0.3)),
              "A3_scaled": (24, 3600, (0.4, 0.3)), "A4": (64, 3600, (0.98, 0.98))}  # fmt: skip
    for name, (bits, reuse, share) in expect.items():
        acc = get_accelerator(name)
        image = encode_image(name, ms)
        assert (acc.word_bits(32), acc.reuse_n, acc.storage_share) == (bits, reuse, share)
        assert image.fault_sites == image.words.size * bits
        assert acc.bits_cdm(image) == (128 * 256 * 24 if name == "A3" else image.fault_sites)
        assert sum(hi - lo for _, lo, hi in acc.fields(32)) == bits
    assert encode_image("A4", ms).words.size == 8 * 32**3 // 64
    with pytest.raises(ParameterError, match="accelerator"):
        get_accelerator("A5")


def test_image_files_and_bytes_round_trip(tmp_path):
    ms = synthetic_motion_set(10, 16, seed=2)
    image = encode_image("A2", ms)
    path = tmp_path / "image-A2.npz"
    image.save(path)
    with np.load(path, allow_pickle=False) as f:
        assert {"word_bits", "indptr", "words"} <= set(f.files)
        assert f["words"].dtype == np.uint64 and f["indptr"].dtype == np.int64
    for again in (Image.load(path), Image.from_bytes(image.to_bytes())):
        assert (again.accelerator, again.grid, again.word_bits) == ("A2", 16, 24)
        assert np.array_equal(again.words, image.words) and np.array_equal(again.indptr, image.indptr)


def test_site_ids_locate_round_trip():
    image = encode_image("A1", synthetic_motion_set(10, 16, seed=2))
    sites = np.arange(image.fault_sites)
    motion, address, bit = image.locate(sites)
    assert np.array_equal(image.site_ids(motion, address, bit), sites)
    assert (bit < image.word_bits).all() and (address < np.diff(image.indptr)[motion]).all()


# --- A3 address width (SPEC §4 accelerator_options.address_bits) ------------------------


def lattice_motion_set():
    """Motion 0 is one voxel; motion 1 a lattice needing 1097 octree nodes (11 bits)."""
    grid = 32
    lattice = [x + grid * y + grid * grid * z for z in range(0, 32, 4) for y in range(0, 32, 4) for x in range(0, 32, 4)]
    return SimpleNamespace(
        grid=grid, reach_m=0.9, n_motions=2,
        swept_indptr=np.array([0, 1, 1 + len(lattice)]), swept_voxels=np.array([0] + lattice, dtype=np.int32),
    )  # fmt: skip


@pytest.mark.parametrize("name", ["A3", "A3_scaled"])
@pytest.mark.parametrize("a", [8, 9, 12, 16])
def test_a3_word_width_entries_and_bits_cdm_follow_the_address_width(name, a):
    ms = synthetic_motion_set(6, 16, seed=3)
    acc = get_accelerator(name, a)
    image = encode_image(name, ms, address_bits=a)
    assert acc.address_bits == a and acc.entries == 2**a
    assert image.word_bits == acc.word_bits(16) == 16 + a
    assert np.array_equal(np.diff(image.indptr), np.full(6, 2**a))
    assert image.fault_sites == 6 * 2**a * (16 + a)
    assert acc.bits_cdm(image) == (128 * 2**a * (16 + a) if name == "A3" else image.fault_sites)
    assert acc.fields(16) == [("status", 0, 16), ("next_addr", 16, 16 + a)]
    everywhere = np.arange(16**3)
    for m in range(ms.n_motions):
        words = image.motion_words(m)
        assert np.array_equal(acc.decode(words, 16), swept(ms, m))
        assert np.array_equal(np.flatnonzero(acc.collision_vector(words, 16, everywhere)), swept(ms, m))
    # The image records its width: models taken from it decode it at the right width.
    from cefsim.accelerators import accelerator_of

    again = Image.from_bytes(image.to_bytes())
    assert accelerator_of(again) is acc
    # Faulty pointers wrap modulo 2^a: flips anywhere in next_addr, decode == hardware.
    rng = np.random.default_rng(a)
    for m in range(ms.n_motions):
        words = image.motion_words(m).copy()
        for _ in range(3):
            words[rng.integers(4)] ^= np.uint64(1) << np.uint64(rng.integers(16, 16 + a))
        assert np.array_equal(acc.decode(words, 16), np.flatnonzero(acc.collision_vector(words, 16, everywhere)))


def test_a3_at_the_default_width_is_todays_image_and_wider_ones_pad_it():
    """a = 8 gives the same bytes whether asked for or not; a wider address keeps every
    entry (the layout does not depend on a while it fits) and adds unused zero entries."""
    ms = synthetic_motion_set(12, 32, seed=4)
    default = encode_image("A3", ms)
    assert default.to_bytes() == encode_image("A3", ms, address_bits=8).to_bytes()
    assert default.word_bits == 24 and get_accelerator("A3") is get_accelerator("A3", 8)
    wide = encode_image("A3", ms, address_bits=10)
    as_rows = wide.words.reshape(12, 1024)
    assert np.array_equal(as_rows[:, :256], default.words.reshape(12, 256)) and not as_rows[:, 256:].any()


def test_a3_refusal_names_the_motion_and_the_width_it_needs_and_a_wide_enough_address_stores_it():
    ms = lattice_motion_set()
    for a in (8, 10):
        with pytest.raises(ParameterError, match=rf"motion 1 needs 1097 octree nodes.*address_bits {a}.*address width of 11 bits") as err:
            encode_image("A3_scaled", ms, address_bits=a)
        assert err.value.field == "accelerator_options.address_bits"
        assert "set accelerator_options.address_bits to 11" in err.value.message
    image = encode_image("A3_scaled", ms, address_bits=11)
    acc = get_accelerator("A3_scaled", 11)
    assert np.array_equal(acc.decode(image.motion_words(1), 32), swept(ms, 1))


def test_address_width_is_refused_out_of_range_and_for_other_accelerators():
    for a in (7, 17, 8.5, "9"):
        with pytest.raises(ParameterError) as err:
            get_accelerator("A3", a)
        assert err.value.field == "accelerator_options.address_bits" and "8 to 16" in err.value.allowed
    for name in ("A1", "A2", "A4"):
        assert get_accelerator(name, 8) is get_accelerator(name)
        with pytest.raises(ParameterError, match="has no address width") as err:
            encode_image(name, synthetic_motion_set(2, 16, seed=0), address_bits=9)
        assert err.value.field == "accelerator_options.address_bits"


def test_a3_model_refuses_words_of_another_width():
    """A model applied to an image of another address width would read pointers wrongly."""
    ms = synthetic_motion_set(3, 16, seed=1)
    image = encode_image("A3", ms, address_bits=9)
    with pytest.raises(ParameterError, match="512 entries given to A3 at address_bits 8"):
        get_accelerator("A3").decode(image.motion_words(0), 16)
    from cefsim.accelerators import motion_slice

    with pytest.raises(ParameterError, match="words of 25 bits given to A3 at address_bits 8"):
        get_accelerator("A3").fault_context(motion_slice(image, ms, 0, 3))
