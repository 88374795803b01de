"""A3 and A3_scaled — octree in SRAM (SPEC §4, paper §3.1, Lian et al. 2018).

Each motion owns ``2^a`` entries of ``16 + a`` bits (the address width ``a`` is
``accelerator_options.address_bits``, 8 to 16, default 8 → 24-bit words): octant ``o``
of the node has its partial flag at bit ``2o`` and its full flag at bit ``2o+1``;
``[16, 16+a)`` is ``next_addr``. Octant ``o`` of a cube at ``(X, Y, Z)`` with half size
``h`` sits at ``(X + (o&1)h, Y + ((o>>1)&1)h, Z + ((o>>2)&1)h)``, which is Morton
order: a node's cube is one contiguous range of Morton codes.

The collision circuit traverses the tree from the root for each obstacle voxel, reading
one entry per level, until it meets a full octant (collision), an empty one (none) or
a one-voxel partial octant (collision). The child of a partial octant is at
``(next_addr + r) mod 2^a``, ``r`` the number of earlier partial-not-full octants of
the node. Every step halves the cube, so even faulty pointers end after ``k`` reads.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..errors import ParameterError, require
from ..grid import check_grid
from ..spec import ADDRESS_BITS_ALLOWED, DEFAULT_ADDRESS_BITS, MAX_ADDRESS_BITS, MIN_ADDRESS_BITS
from .base import (
    CHUNKS,
    Accelerator,
    MotionSlice,
    chunk_range,
    exposed_directions,
    neighbour,
    output_arrays,
    sites_by_motion,
)

A3_CDCS = 128  # collision-detection circuits of A3, SPEC §4
STATUS_BITS = 16  # two flags per octant; next_addr starts here


class Octree(Accelerator):
    """A3 with address width ``address_bits`` (``a``): ``2^a`` entries of ``16 + a`` bits."""

    name = "A3"
    reuse_n = 1
    storage_share = (0.4, 0.3)

    def __init__(self, address_bits: int = DEFAULT_ADDRESS_BITS):
        require(
            isinstance(address_bits, (int, np.integer)) and MIN_ADDRESS_BITS <= address_bits <= MAX_ADDRESS_BITS,
            "accelerator_options.address_bits",
            f"{address_bits!r} is not a valid address width for {self.name}",
            ADDRESS_BITS_ALLOWED,
        )
        self.address_bits = int(address_bits)

    @classmethod
    def address_bits_of(cls, word_bits: int) -> int:
        """The address width ``a`` of an image whose words have ``word_bits = 16 + a`` bits."""
        return int(word_bits) - STATUS_BITS

    @property
    def entries(self) -> int:
        """``2^a`` entries per motion."""
        return 1 << self.address_bits

    def word_bits(self, grid: int) -> int:
        return STATUS_BITS + self.address_bits

    def fields(self, grid: int) -> list[tuple[str, int, int]]:
        return [("status", 0, STATUS_BITS), ("next_addr", STATUS_BITS, STATUS_BITS + self.address_bits)]

    def bits_cdm(self, image) -> int:
        return A3_CDCS * self.entries * self.word_bits(image.grid)

    def encode_motions(self, voxels, indptr, grid, first_motion=0):
        k = check_grid(grid)
        indptr = np.asarray(indptr, dtype=np.int64)
        words, nodes = _encode(np.asarray(voxels, dtype=np.int32), indptr, k, self.entries)
        over = np.flatnonzero(nodes > self.entries)
        if over.size:
            m, n = int(over[0]), int(nodes[over[0]])
            need = int(n - 1).bit_length()
            hint = (
                f"set accelerator_options.address_bits to {need} or more"
                if need <= MAX_ADDRESS_BITS
                else f"more than the widest {MAX_ADDRESS_BITS}-bit address"
            )
            raise ParameterError(
                "accelerator_options.address_bits",
                f"motion {first_motion + m} needs {n} octree nodes, more than the {self.entries} entries of "
                f"{self.name} at address_bits {self.address_bits}; storing it needs an address width of "
                f"{need} bits ({hint})",
                f"at most {self.entries} octree nodes per motion at address_bits {self.address_bits}; "
                f"address_bits {ADDRESS_BITS_ALLOWED}",
            )
        return words.ravel(), np.arange(indptr.size, dtype=np.int64) * self.entries

    def _check_words(self, n_words: int) -> None:
        require(
            n_words == self.entries,
            "words",
            f"{n_words} entries given to {self.name} at address_bits {self.address_bits}",
            f"{self.entries} entries per motion (the model of the image's own address width)",
        )

    def decode(self, words, grid):
        self._check_words(len(words))
        words = [int(w) for w in words]
        mask = self.entries - 1
        space = np.zeros((grid, grid, grid), dtype=bool)  # indexed [z, y, x]
        stack = [(0, 0, 0, 0, grid)]
        while stack:
            address, x, y, z, size = stack.pop()
            w, h, r = words[address], size // 2, 0
            for o in range(8):
                ox, oy, oz = x + (o & 1) * h, y + (o >> 1 & 1) * h, z + (o >> 2 & 1) * h
                status = w >> 2 * o & 3
                if status & 2 or (status == 1 and h == 1):
                    space[oz : oz + h, oy : oy + h, ox : ox + h] = True
                elif status == 1:
                    stack.append(((w >> STATUS_BITS) + r & mask, ox, oy, oz, h))
                r += status == 1
        return np.flatnonzero(space.ravel()).astype(np.int32)

    def collision_vector(self, words, grid, obstacles, reads=None):
        self._check_words(len(words))
        words = np.asarray(words, dtype=np.int64)  # entries are 16 + a ≤ 32 bits
        v = np.asarray(obstacles, dtype=np.int64)
        point = np.stack([v % grid, v // grid % grid, v // (grid * grid)])
        hit = np.zeros(v.size, dtype=bool)
        todo = np.arange(v.size)  # obstacle voxels still descending
        address = np.zeros(v.size, dtype=np.int64)
        origin = np.zeros((3, v.size), dtype=np.int64)
        h = grid // 2
        while todo.size:
            if reads is not None:
                np.add.at(reads, address, 1)
            w = words[address]
            upper = point[:, todo] - origin >= h
            o = upper[0] | upper[1].astype(np.int64) << 1 | upper[2].astype(np.int64) << 2
            status = w >> 2 * o & 3
            partial = status == 1
            hit[todo[(status & 2) > 0]] = True
            if h == 1:
                hit[todo[partial]] = True
                break
            r = sum((j < o) & ((w >> 2 * j & 3) == 1) for j in range(7))
            todo, origin = todo[partial], (origin + upper * h)[:, partial]
            address = (w >> STATUS_BITS) + r & self.entries - 1
            address = address[partial]
            h //= 2
        return hit

    def fault_context(self, part: MotionSlice) -> tuple:
        k = check_grid(part.grid)
        require(
            part.word_bits == self.word_bits(part.grid),
            "image",
            f"words of {part.word_bits} bits given to {self.name} at address_bits {self.address_bits}",
            f"{self.word_bits(part.grid)}-bit words (the model of the image's own address width)",
        )
        codes, positions = _morton_order(part.voxels, part.voxel_indptr, k)
        by_code = part.voxels[positions]
        exposed = exposed_directions(part.voxels, part.voxel_indptr, k)[positions]
        cube = _node_cubes(part.words, part.word_indptr, part.grid, self.entries - 1)
        return codes, by_code, exposed, cube

    def candidate_sites(self, part, context):
        # Entries the fault-free traversal never reads (unused ones) cannot change S'_b.
        reached = np.flatnonzero(context[3][:, 3] > 0)
        wb = part.word_bits
        return (reached[:, None] * wb + np.arange(wb)).ravel()

    def site_effects(self, part, context, sites, with_added, out):
        codes, by_code, exposed, cube = context
        return _site_effects(
            part.words, part.word_indptr, part.voxels, part.voxel_indptr, codes, by_code, exposed, cube, part.grid,
            check_grid(part.grid), self.entries - 1, part.word_bits, int(np.diff(part.voxel_indptr).max(initial=0)), sites, sites_by_motion(part, sites), with_added,
            *output_arrays(out),
        )  # fmt: skip


class OctreeScaled(Octree):
    """A3 with one CDC per motion and inter-query reuse: same words, own ``N`` and
    ``|bits_CDM|`` (everything the motions store)."""

    name = "A3_scaled"
    reuse_n = 3600

    def bits_cdm(self, image) -> int:
        return Accelerator.bits_cdm(self, image)


@njit(cache=True, inline="always")
def _morton(x, y, z, k):
    """Morton code with x in the lowest bit of each 3-bit group (= octant order)."""
    code = np.int64(0)
    for i in range(k):
        code |= ((x >> i) & 1) << (3 * i) | ((y >> i) & 1) << (3 * i + 1) | ((z >> i) & 1) << (3 * i + 2)
    return code


@njit(cache=True, parallel=True)
def _morton_order(voxels, indptr, k):
    """Each motion's swept voxels in Morton order: ``(codes int64, positions int64)``,
    ``positions`` indexing ``voxels``."""
    codes = np.empty(voxels.size, dtype=np.int64)
    positions = np.empty(voxels.size, dtype=np.int64)
    mask = (1 << k) - 1
    for m in prange(indptr.size - 1):
        v = voxels[indptr[m] : indptr[m + 1]]
        c = np.empty(v.size, dtype=np.int64)
        for i in range(v.size):
            c[i] = _morton(v[i] & mask, (v[i] >> k) & mask, v[i] >> 2 * k, k)
        order = np.argsort(c)
        codes[indptr[m] : indptr[m + 1]] = c[order]
        positions[indptr[m] : indptr[m + 1]] = indptr[m] + order
    return codes, positions


@njit(cache=True, parallel=True)
def _encode(voxels, indptr, k, entries):
    """Breadth-first octree of each motion: ``(words (M, entries) uint64, nodes (M,))``.
    ``nodes`` may exceed ``entries``; then only the first ``entries`` words are kept."""
    size = 1 << k
    words = np.zeros((indptr.size - 1, entries), dtype=np.uint64)
    nodes = np.zeros(indptr.size - 1, dtype=np.int64)
    for m in prange(indptr.size - 1):
        v = voxels[indptr[m] : indptr[m + 1]]
        codes = np.empty(v.size, dtype=np.int64)
        for i in range(v.size):
            codes[i] = _morton(v[i] % size, (v[i] // size) % size, v[i] // (size * size), k)
        codes.sort()
        cap = 1 + v.size * k  # one node per level per voxel at most
        base = np.zeros(cap, dtype=np.int64)  # Morton code of the node's origin
        lo = np.zeros(cap, dtype=np.int64)  # its voxels are codes[lo:hi]
        hi = np.zeros(cap, dtype=np.int64)
        level = np.zeros(cap, dtype=np.int64)
        hi[0] = v.size
        tail = 1
        for node in range(cap):
            if node == tail:
                break
            q = np.int64(1) << 3 * (k - 1 - level[node])  # voxels per octant
            status = np.int64(0)
            first_child = -1
            cursor = lo[node]
            for o in range(8):
                end = cursor + np.searchsorted(codes[cursor : hi[node]], base[node] + (o + 1) * q)
                n = end - cursor
                if n == q:
                    status |= np.int64(2) << 2 * o
                elif n > 0:
                    status |= np.int64(1) << 2 * o
                    if first_child < 0:
                        first_child = tail
                    base[tail], lo[tail], hi[tail], level[tail] = base[node] + o * q, cursor, end, level[node] + 1
                    tail += 1
                cursor = end
            if node < entries:
                words[m, node] = np.uint64(status | max(first_child, 0) << 16)
        nodes[m] = tail
    return words, nodes


@njit(cache=True, parallel=True)
def _node_cubes(words, word_indptr, size, address_mask):
    """Cube ``(x, y, z, size)`` of every entry in the fault-free tree, int64 (n_words, 4);
    size 0 for entries the traversal never reaches."""
    cube = np.zeros((words.size, 4), dtype=np.int64)
    for m in prange(word_indptr.size - 1):
        off = word_indptr[m]
        queue = np.zeros(word_indptr[m + 1] - off, dtype=np.int64)
        cube[off, 3] = size
        tail = 1
        for head in range(queue.size):
            if head == tail:
                break
            a = queue[head]
            w = np.int64(words[off + a])
            h = cube[off + a, 3] // 2
            r = 0
            for o in range(8):
                if (w >> 2 * o) & 3 == 1:
                    c = ((w >> 16) + r) & address_mask
                    r += 1
                    if h > 1 and cube[off + c, 3] == 0:
                        cube[off + c, 0] = cube[off + a, 0] + (o & 1) * h
                        cube[off + c, 1] = cube[off + a, 1] + ((o >> 1) & 1) * h
                        cube[off + c, 2] = cube[off + a, 2] + ((o >> 2) & 1) * h
                        cube[off + c, 3] = h
                        queue[tail] = c
                        tail += 1
    return cube


@njit(cache=True, inline="always")
def _partials_before(w, o):
    """``r``: octants before ``o`` in entry ``w`` with partial flag set and full flag clear."""
    t = w & ~(w >> 1) & 0x5555 & ((1 << 2 * o) - 1)  # one bit per such octant, at even positions
    t = (t & 0x3333) + ((t >> 2) & 0x3333)
    t = (t & 0x0F0F) + ((t >> 4) & 0x0F0F)
    return (t & 0xFF) + (t >> 8)


@njit(cache=True, inline="always")
def _entry(entries, fa, fv, nf, address):
    """Entry ``address`` of the motion with the faulty entries ``fa[:nf]`` → ``fv[:nf]``
    (one for a single bit flip, one per word a multi-cell upset touches)."""
    for j in range(nf):
        if fa[j] == address:
            return fv[j]
    return np.int64(entries[address])


@njit(cache=True)
def _detects(entries, fa, fv, nf, p, x, y, z, size, address_mask):
    """The hardware traversal for voxel ``(x, y, z)`` (relative to the cube of node
    ``p``, side ``size``) started at ``p``, every read seeing the faulty entries — the
    path from the root to ``p`` reads only its unchanged ancestors."""
    address = p
    h = size >> 1
    ox = oy = oz = 0
    while True:
        w = _entry(entries, fa, fv, nf, address)
        o = (1 if x - ox >= h else 0) | (2 if y - oy >= h else 0) | (4 if z - oz >= h else 0)
        status = (w >> 2 * o) & 3
        if status & 2:
            return True
        if status == 0:
            return False
        if h == 1:
            return True
        address = ((w >> 16) + _partials_before(w, o)) & address_mask
        ox += (o & 1) * h
        oy += ((o >> 1) & 1) * h
        oz += ((o >> 2) & 1) * h
        h >>= 1


@njit(cache=True)
def _undetected(entries, fa, fv, nf, p, address_mask, side, first, codes, lo, hi, stack, lost, n):
    """Swept voxels ``codes[lo:hi]`` (Morton order, inside the cube of node ``p`` of
    side ``side`` and Morton code ``first``) that the faulty tree does not detect, found
    by descending the tree and the Morton range together: an empty octant loses its
    whole sub-range, a full or one-voxel partial octant keeps it, a partial one is
    descended. Appends their positions in ``codes`` to ``lost[n:]``; returns the new
    ``n``."""
    stack[0, 0], stack[0, 1], stack[0, 2], stack[0, 3], stack[0, 4] = p, first, side, lo, hi
    top = 1
    while top:
        top -= 1
        address, base, s, a, b = stack[top, 0], stack[top, 1], stack[top, 2], stack[top, 3], stack[top, 4]
        w = _entry(entries, fa, fv, nf, address)
        h = s >> 1
        shift = 0  # log2 of the voxels per octant, h³
        while (1 << shift) < h * h * h:
            shift += 1
        cursor = a
        while cursor < b:  # runs of equal octant; ranges are short, so scan linearly
            o = (codes[cursor] - base) >> shift
            end = cursor + 1
            while end < b and (codes[end] - base) >> shift == o:
                end += 1
            status = (w >> 2 * o) & 3
            if status == 0:
                for i in range(cursor, end):
                    lost[n] = i
                    n += 1
            elif status == 1 and h > 1:
                stack[top, 0] = ((w >> 16) + _partials_before(w, o)) & address_mask
                stack[top, 1], stack[top, 2], stack[top, 3], stack[top, 4] = base + (o << shift), h, cursor, end
                top += 1
            cursor = end
    return n


@njit(cache=True)
def _added(entries, fa, fv, nf, p, cx, cy, cz, cs, in_swept, codes, size, k, address_mask, stack, avox, start, fill):
    """Decode the faulty subtree of node ``p`` (cube ``(cx, cy, cz)``, side ``cs``) and
    count the decoded voxels outside the swept space (dense mask ``in_swept``, Morton
    ``codes``); with ``fill`` also write them from ``avox[start]``. Counting alone needs
    no enumeration: a decoded cube adds its volume minus the swept voxels in its Morton
    range. Descent halves the cube, so it terminates."""
    stack[0, 0], stack[0, 1], stack[0, 2], stack[0, 3], stack[0, 4] = p, cx, cy, cz, cs
    top = 1
    n = 0
    while top:
        top -= 1
        address, x, y, z, s = stack[top, 0], stack[top, 1], stack[top, 2], stack[top, 3], stack[top, 4]
        w = _entry(entries, fa, fv, nf, address)
        h = s >> 1
        for o in range(8):
            ox, oy, oz = x + (o & 1) * h, y + ((o >> 1) & 1) * h, z + ((o >> 2) & 1) * h
            status = (w >> 2 * o) & 3
            if status & 2 or (status == 1 and h == 1):
                if not fill:
                    first = _morton(ox, oy, oz, k)
                    n += h * h * h - (np.searchsorted(codes, first + h * h * h) - np.searchsorted(codes, first))
                    continue
                for vz in range(oz, oz + h):
                    for vy in range(oy, oy + h):
                        for vx in range(ox, ox + h):
                            v = vx + size * (vy + size * vz)
                            if not in_swept[v]:
                                avox[start + n] = v
                                n += 1
            elif status == 1:
                stack[top, 0] = ((w >> 16) + _partials_before(w, o)) & address_mask
                stack[top, 1], stack[top, 2], stack[top, 3], stack[top, 4] = ox, oy, oz, h
                top += 1
    return n


@njit(cache=True, parallel=True)
def _site_effects(
    words, word_indptr, voxels, voxel_indptr, codes, by_code, exposed, cube, size, k, address_mask, wb, max_voxels,
    sites, site_ptr, with_added, fill, cip, cvox, aip, avox,
):  # fmt: skip
    """Exact effect of flips in A3 entries.

    A flip in node ``p`` only changes the space inside ``p``'s cube: the path to any
    other voxel never reads ``p``. Inside, only octants of ``p`` whose state or child
    address changed can differ: the flipped octant, plus every partial octant whose
    child moved — all of them for a ``next_addr`` flip, the later ones when a status
    flip changes ``r``. Their swept voxels (one Morton range each) are checked by
    descending the faulty tree together with the range; the undetected ones are
    ``C_b``. A face of a critical voxel is covered when its neighbour is in ``S_m`` or in
    ``A_b``, which can only lie in a changed octant (checked by the hardware traversal).
    Faulty pointers may lead into unused entries, other nodes or ``p`` itself; every
    read of ``p`` sees the faulty word.
    """
    cef = np.zeros(sites.size, dtype=np.int32)
    cs = np.zeros(sites.size, dtype=np.int32)
    n_added = np.zeros(sites.size, dtype=np.int32)
    n_motions = word_indptr.size - 1
    for chunk in prange(CHUNKS):
        in_swept = np.zeros(size**3, dtype=np.bool_)
        stack = np.empty((8 * k + 1, 5), dtype=np.int64)
        lost = np.empty(max_voxels, dtype=np.int64)
        fa = np.empty(1, dtype=np.int64)  # the one faulty entry (address, word)
        fv = np.empty(1, dtype=np.int64)
        first_motion, stop_motion = chunk_range(n_motions, chunk)
        for m in range(first_motion, stop_motion):
            entries = words[word_indptr[m] : word_indptr[m + 1]]
            v0, v1 = voxel_indptr[m], voxel_indptr[m + 1]
            in_swept[voxels[v0:v1]] = True
            motion_codes = codes[v0:v1]
            for s in range(site_ptr[m], site_ptr[m + 1]):
                word = sites[s] // wb
                bit = sites[s] % wb
                ox, oy, oz, side = cube[word, 0], cube[word, 1], cube[word, 2], cube[word, 3]
                if side == 0:
                    continue
                p = word - word_indptr[m]
                faulty = np.int64(entries[p]) ^ (np.int64(1) << bit)
                fa[0], fv[0] = p, faulty
                w = np.int64(entries[p])
                octant = bit >> 1
                shifts_r = bit < 16 and ((w >> 2 * octant) & 3 == 1) != ((faulty >> 2 * octant) & 3 == 1)
                changed = 0  # bit o set when octant o of p changed
                for o in range(8):
                    if o == octant or ((w >> 2 * o) & 3 == 1 and (bit >= 16 or (shifts_r and o > octant))):
                        changed |= 1 << o
                first = _morton(ox, oy, oz, k)
                half = side >> 1
                q = half * half * half  # voxels per octant
                n = 0
                for o in range(8):
                    if not (changed >> o) & 1:
                        continue
                    lo = np.searchsorted(motion_codes, first + o * q)
                    hi = np.searchsorted(motion_codes, first + (o + 1) * q)
                    n_lost = _undetected(entries, fa, fv, 1, p, address_mask, side, first, motion_codes, lo, hi, stack, lost, 0)
                    for i in range(n_lost):
                        v = by_code[v0 + lost[i]]
                        if fill:
                            cvox[cip[s] + n] = v
                        n += 1
                        e = exposed[v0 + lost[i]]  # faces toward S_m are covered anyway
                        for d in range(6):
                            if not (e >> d) & 1:
                                continue
                            u = neighbour(v, d, k)
                            if u < 0:
                                cef[s] += 1
                            else:
                                ux, uy, uz = (u & (size - 1)) - ox, ((u >> k) & (size - 1)) - oy, (u >> 2 * k) - oz
                                inside = 0 <= ux < side and 0 <= uy < side and 0 <= uz < side
                                uo = (1 if ux >= half else 0) | (2 if uy >= half else 0) | (4 if uz >= half else 0)
                                if not (
                                    inside
                                    and (changed >> uo) & 1
                                    and _detects(entries, fa, fv, 1, p, ux, uy, uz, side, address_mask)
                                ):
                                    cef[s] += 1
                cs[s] = n
                if fill:
                    cvox[cip[s] : cip[s] + n].sort()
                if with_added or fill:
                    n_added[s] = _added(
                        entries, fa, fv, 1, p, ox, oy, oz, side, in_swept, motion_codes, size, k, address_mask, stack,
                        avox, aip[s], fill,
                    )  # fmt: skip
                    if fill:
                        avox[aip[s] : aip[s] + n_added[s]].sort()
            in_swept[voxels[v0:v1]] = False
    return cef, cs, n_added

