"""The interface every CDM model implements, memory images and shared kernels.

A CDM model (one per accelerator of SPEC §4) knows three things about a motion's stored
words: how to build them from a swept space (``encode``), which voxels they represent
(``decode``), and how the collision-detection hardware answers obstacle voxels from them
(``collision_vector``). The fast Phase 1 engine additionally asks each model for the
exact fault effect of a bit flip without simulation (``fault_context``,
``candidate_sites``, ``site_effects``); ``cefsim.phase1`` checks it against the golden
path, which only uses ``collision_vector`` and ``decode``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable

import numpy as np
from numba import njit, prange

from ..archive import NpzArchive

Progress = Callable[[int, int], None] | None


@dataclass(frozen=True, eq=False)
class MotionSlice:
    """Motions ``[first, first + n_motions)`` of an image and its motion set, rebased.

    ``word_indptr`` and ``voxel_indptr`` start at 0; a *local* site id is the global id
    minus ``site_offset``. The fast kernels work on slices so that a shard only touches
    its own motions.
    """

    grid: int
    word_bits: int
    first: int  # global index of the slice's first motion
    word_offset: int  # global address of the slice's first word
    words: np.ndarray  # uint64, the slice's words
    word_indptr: np.ndarray  # int64, n_motions + 1
    voxels: np.ndarray  # int32, swept voxels, ascending per motion
    voxel_indptr: np.ndarray  # int64, n_motions + 1

    @property
    def n_motions(self) -> int:
        return self.word_indptr.size - 1

    @property
    def n_sites(self) -> int:
        return int(self.word_indptr[-1]) * self.word_bits

    @property
    def site_offset(self) -> int:
        """Global site id of the slice's first bit."""
        return self.word_offset * self.word_bits


def motion_slice(image: "Image", motion_set, start: int, stop: int) -> MotionSlice:
    """Motions ``[start, stop)`` of ``image`` and ``motion_set`` as a :class:`MotionSlice`."""
    w0, w1 = int(image.indptr[start]), int(image.indptr[stop])
    sip = np.asarray(motion_set.swept_indptr, dtype=np.int64)
    v0, v1 = int(sip[start]), int(sip[stop])
    return MotionSlice(
        grid=image.grid,
        word_bits=image.word_bits,
        first=start,
        word_offset=w0,
        words=image.words[w0:w1],
        word_indptr=image.indptr[start : stop + 1] - w0,
        voxels=np.asarray(motion_set.swept_voxels[v0:v1], dtype=np.int32),
        voxel_indptr=sip[start : stop + 1] - v0,
    )


class Accelerator(ABC):
    """A CDM model: the bit-accurate word format of one accelerator and its hardware.

    Attributes
    ----------
    name : str
        SPEC §4 id.
    reuse_n : int
        ``N`` of SPEC §7 Eq. 2 (collision queries per load of the image).
    storage_share : (float, float)
        Fraction of CDM (area, power) spent on storage, SPEC §8.
    """

    name: str
    reuse_n: int
    storage_share: tuple[float, float]

    @abstractmethod
    def word_bits(self, grid: int) -> int:
        """Bits per stored word."""

    @abstractmethod
    def fields(self, grid: int) -> list[tuple[str, int, int]]:
        """Fields of a word as ``(name, lo_bit, hi_bit)``, bits ``[lo, hi)``, for the
        bit-position ranking (most significant bit of each field first)."""

    @abstractmethod
    def encode_motions(
        self, voxels: np.ndarray, indptr: np.ndarray, grid: int, first_motion: int = 0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Encode many motions: CSR swept spaces → ``(words uint64, word_indptr int64)``.

        ``first_motion`` is the global index of the first one, for error messages.
        """

    @abstractmethod
    def decode(self, words: np.ndarray, grid: int) -> np.ndarray:
        """Words of one motion (any words, faulty included) → int32 voxels, ascending."""

    @abstractmethod
    def collision_vector(
        self, words: np.ndarray, grid: int, obstacles: np.ndarray, reads: np.ndarray | None = None
    ) -> np.ndarray:
        """The hardware's answer per obstacle voxel (Algorithm 1, line 7).

        Parameters
        ----------
        words : uint64, shape (n_words,)
            One motion's stored words.
        obstacles : int, shape (n,)
            Obstacle voxels (linear indices).
        reads : int64, shape (n_words,), optional
            Incremented in place by the number of reads of each word for this query.

        Returns
        -------
        bool, shape (n,) — ``True`` where the obstacle voxel collides with the motion.
        """

    def count_reads(self, words: np.ndarray, grid: int, obstacles: np.ndarray, reads: np.ndarray) -> None:
        """Add one query's reads of every word to ``reads`` (int64, shape (n_words,)):
        what ``collision_vector`` counts, without needing its answer."""
        self.collision_vector(words, grid, obstacles, reads)

    # --- fast engine (see cefsim.phase1) -------------------------------------------

    @abstractmethod
    def fault_context(self, part: MotionSlice) -> tuple:
        """Per-motion arrays the fast kernels need, derived from the fault-free slice."""

    @abstractmethod
    def candidate_sites(self, part: MotionSlice, context: tuple) -> np.ndarray:
        """Local site ids (int64, ascending) outside of which every flip provably has no
        effect (``C_b = A_b = ∅``), so they need no computation."""

    @abstractmethod
    def site_effects(
        self, part: MotionSlice, context: tuple, sites: np.ndarray, with_added: bool, out: "EffectBuffers | None"
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact fault effect of each local site (ascending).

        Returns ``(cef int32, cs_volume int32, n_added int32)``; ``n_added`` is only
        computed when ``with_added`` (zeros otherwise). With ``out`` the critical and
        added voxels are also written, ascending, into its CSR slots.
        """

    # --- derived -----------------------------------------------------------------

    def encode(self, swept: np.ndarray, grid: int) -> np.ndarray:
        """One motion's swept space (int32 voxels, ascending) → its words, address order."""
        voxels = np.asarray(swept, dtype=np.int32)
        words, _ = self.encode_motions(voxels, np.array([0, voxels.size], dtype=np.int64), grid)
        return words

    def query(self, words: np.ndarray, grid: int, obstacles: np.ndarray, reads: np.ndarray | None = None) -> bool:
        """One collision query: does the motion collide with any obstacle voxel?

        The model evaluates every obstacle voxel (no early exit), so ``reads`` counts
        the reads of a complete query.
        """
        return bool(self.collision_vector(words, grid, obstacles, reads).any())

    def bits_cdm(self, image: "Image") -> int:
        """SPEC §4 ``|bits_CDM|``: everything the motions store."""
        return int(image.indptr[-1]) * image.word_bits

    def __repr__(self) -> str:
        return f"<Accelerator {self.name}>"


@dataclass(frozen=True, eq=False)
class EffectBuffers:
    """CSR output slots for critical and added voxels of a list of sites."""

    critical_indptr: np.ndarray  # int64, n_sites + 1
    critical_voxels: np.ndarray  # int32
    added_indptr: np.ndarray  # int64, n_sites + 1
    added_voxels: np.ndarray  # int32


@dataclass(frozen=True, eq=False)
class Image(NpzArchive):
    """The stored words of every motion (SPEC §11 ``image-<accelerator>.npz``).

    Attributes
    ----------
    accelerator : str
        SPEC §4 id.
    grid : int
        ``G``.
    word_bits : int
        Bits per word.
    indptr : int64, shape (n_motions + 1,)
        Motion ``m`` owns ``words[indptr[m]:indptr[m+1]]``, in address order.
    words : uint64, shape (indptr[-1],)
    """

    accelerator: str
    grid: int
    word_bits: int
    indptr: np.ndarray
    words: np.ndarray

    @property
    def n_motions(self) -> int:
        return self.indptr.size - 1

    @property
    def fault_sites(self) -> int:
        """Number of stored bits, one fault site each."""
        return int(self.indptr[-1]) * self.word_bits

    def motion_words(self, motion: int) -> np.ndarray:
        """Words of one motion (a view)."""
        return self.words[self.indptr[motion] : self.indptr[motion + 1]]

    def site_ids(self, motion, address, bit) -> np.ndarray:
        """``(motion, address, bit)`` → global site ids ``(indptr[motion] + address)·word_bits + bit``."""
        return (self.indptr[np.asarray(motion)] + np.asarray(address, dtype=np.int64)) * self.word_bits + np.asarray(
            bit, dtype=np.int64
        )

    def locate(self, sites: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Global site ids → ``(motion, address, bit)`` int64 arrays."""
        sites = np.asarray(sites, dtype=np.int64)
        word, bit = np.divmod(sites, self.word_bits)
        motion = np.searchsorted(self.indptr, word, side="right") - 1
        return motion, word - self.indptr[motion], bit

    def _arrays(self) -> dict[str, np.ndarray]:
        return {
            "accelerator": np.array(self.accelerator),
            "grid": np.array(self.grid, dtype=np.int64),
            "word_bits": np.array(self.word_bits, dtype=np.int64),
            "indptr": self.indptr,
            "words": self.words,
        }

    @classmethod
    def _from_arrays(cls, a) -> "Image":
        return cls(
            accelerator=str(a["accelerator"]),
            grid=int(a["grid"]),
            word_bits=int(a["word_bits"]),
            indptr=np.asarray(a["indptr"], dtype=np.int64),
            words=np.asarray(a["words"], dtype=np.uint64),
        )

    @classmethod
    def load(cls, path) -> "Image":
        with np.load(path, allow_pickle=False) as a:
            return cls._from_arrays(a)

    def write(self, target) -> None:
        """Write the SPEC §11 file (keys ``word_bits``, ``indptr``, ``words``, plus
        ``accelerator`` and ``grid``) into the binary file ``target``, array by array."""
        np.savez(target, **self._arrays())


CHUNKS = 32


@njit(cache=True, inline="always")
def chunk_range(n, chunk):
    """Motions ``[lo, hi)`` of chunk ``chunk`` of ``CHUNKS`` over ``n`` motions."""
    return chunk * n // CHUNKS, (chunk + 1) * n // CHUNKS


@njit(cache=True, inline="always")
def neighbour(v, d, k):
    """Linear index of the neighbour of voxel ``v`` in direction ``d`` (SPEC order
    -x, +x, -y, +y, -z, +z) on a grid of side ``2^k``, or -1 outside the grid."""
    axis = d >> 1
    c = (v >> (axis * k)) & ((1 << k) - 1)  # shifts: G = 2^k, and division is slow
    if d & 1:
        return -1 if c == (1 << k) - 1 else v + (1 << (axis * k))
    return -1 if c == 0 else v - (1 << (axis * k))


@njit(cache=True, inline="always")
def exposed_of(v, where, k):
    """``(directions, count)`` of swept voxel ``v``'s exposed faces: bit ``d`` set when its
    neighbour in direction ``d`` is outside the grid or not swept (``where`` < 0, the
    motion's map of :func:`index_voxels`), and how many."""
    e = 0
    n = 0
    for d in range(6):
        u = neighbour(v, d, k)
        if u < 0 or where[u] < 0:
            e |= 1 << d
            n += 1
    return e, n


@njit(cache=True, inline="always")
def index_voxels(where, swept):
    """Dense voxel → position map of one motion: ``where[swept[i]] = i``. A chunk of
    motions shares one scratch ``where`` (all -1), cleared by :func:`clear_voxels`."""
    for i in range(swept.size):
        where[swept[i]] = i


@njit(cache=True, inline="always")
def clear_voxels(where, swept):
    for i in range(swept.size):
        where[swept[i]] = -1


@njit(cache=True, parallel=True)
def exposed_directions(voxels, indptr, k):
    """Per voxel of each motion, bit ``d`` set (uint8) when its neighbour in direction
    ``d`` (SPEC order -x, +x, -y, +y, -z, +z) is outside the motion's swept space or the
    grid of side ``2^k``. Aligned with ``voxels``."""
    out = np.empty(voxels.size, dtype=np.uint8)
    n_motions = indptr.size - 1
    for chunk in prange(CHUNKS):
        where = np.full(1 << 3 * k, -1, dtype=np.int32)
        first, stop = chunk_range(n_motions, chunk)
        for m in range(first, stop):
            swept = voxels[indptr[m] : indptr[m + 1]]
            index_voxels(where, swept)
            for i in range(swept.size):
                out[indptr[m] + i] = exposed_of(swept[i], where, k)[0]
            clear_voxels(where, swept)
    return out


def exposed_face_counts(voxels: np.ndarray, indptr: np.ndarray, k: int) -> np.ndarray:
    """Per voxel, the number of its faces not covered by its motion's swept space (grid
    boundary exposed): the CEF of losing that voxel alone; int8 aligned with ``voxels``."""
    return np.bitwise_count(exposed_directions(voxels, indptr, k)).astype(np.int8)


def sites_by_motion(part: MotionSlice, sites: np.ndarray) -> np.ndarray:
    """CSR pointer (int64, n_motions + 1) of ascending local ``sites`` by motion."""
    return np.searchsorted(sites, part.word_indptr * part.word_bits).astype(np.int64)


_NO_POINTER = np.zeros(1, dtype=np.int64)
_NO_VOXELS = np.zeros(0, dtype=np.int32)


def output_arrays(out: EffectBuffers | None) -> tuple[bool, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(fill, critical_indptr, critical_voxels, added_indptr, added_voxels)`` for the
    kernels, which take arrays of fixed types (empty ones when not filling)."""
    if out is None:
        return False, _NO_POINTER, _NO_VOXELS, _NO_POINTER, _NO_VOXELS
    return True, out.critical_indptr, out.critical_voxels, out.added_indptr, out.added_voxels
