"""Naive oracles written from SPEC §1, §4–§6 and §15 alone.

Nothing here imports ``cefsim``: words are plain Python ints, voxel sets are Python
``set``s of linear indices ``x + G·y + G²·z`` (SPEC §1). Every function reads the spec
the slow way — loops over words and bits, a recursive octree walk, six neighbours per
voxel — so that a wrong decoder, face rule or counting rule in the engine cannot also
be wrong here by sharing code with it.
"""

from __future__ import annotations

from dataclasses import dataclass

# The six axis directions of SPEC §5.
DIRECTIONS = ((-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0), (0, 0, -1), (0, 0, 1))


def log2(grid: int) -> int:
    k = 0
    while (1 << k) < grid:
        k += 1
    assert 1 << k == grid, grid
    return k


def index(x: int, y: int, z: int, grid: int) -> int:
    """SPEC §1: voxel (x, y, z) has linear index x + G·y + G²·z."""
    return x + grid * y + grid * grid * z


def coords(v: int, grid: int) -> tuple[int, int, int]:
    return v % grid, (v // grid) % grid, v // (grid * grid)


def bit(word: int, i: int) -> int:
    return (word >> i) & 1


def field(word: int, lo: int, width: int) -> int:
    """Unsigned value of bits [lo, lo + width) of ``word``, read bit by bit (bit 0 the
    least significant, SPEC §4)."""
    value = 0
    for i in range(width):
        if bit(word, lo + i):
            value += 1 << i
    return value


# --- word widths (SPEC §4 table) -----------------------------------------------------


def word_bits(name: str, grid: int, address_bits: int = 8) -> int:
    k = log2(grid)
    return {"A1": 3 * k, "A2": 6 * k, "A3": 16 + address_bits, "A3_scaled": 16 + address_bits, "A4": 64}[name]


# --- decoders (SPEC §4) --------------------------------------------------------------


def decode_a1(words, grid: int) -> set[int]:
    """A1: one word per voxel, [0,k) x, [k,2k) y, [2k,3k) z."""
    k = log2(grid)
    out = set()
    for w in words:
        out.add(index(field(w, 0, k), field(w, k, k), field(w, 2 * k, k), grid))
    return out


def decode_a2(words, grid: int) -> set[int]:
    """A2: [0,3k) min corner as A1, [3k,6k) max corner as A1; a box with any min above
    its max covers nothing."""
    k = log2(grid)
    out = set()
    for w in words:
        x1, y1, z1 = field(w, 0, k), field(w, k, k), field(w, 2 * k, k)
        x2, y2, z2 = field(w, 3 * k, k), field(w, 4 * k, k), field(w, 5 * k, k)
        if x1 > x2 or y1 > y2 or z1 > z2:
            continue
        for z in range(z1, z2 + 1):
            for y in range(y1, y2 + 1):
                for x in range(x1, x2 + 1):
                    out.add(index(x, y, z, grid))
    return out


def decode_a3(words, grid: int, address_bits: int) -> set[int]:
    """A3 / A3_scaled: the root (address 0) covers the grid; octant o of the cube at
    (X, Y, Z) with half size h has origin (X + (o&1)h, Y + ((o>>1)&1)h, Z + ((o>>2)&1)h);
    partial flag at bit 2o, full flag at bit 2o+1, next_addr at [16, 16+a). Full flag
    set → the whole octant; else partial flag → one voxel is in the space, a larger
    octant descends into (next_addr + r) mod 2^a, r = earlier octants of the node with
    partial set and full clear; else empty."""
    entries = 1 << address_bits
    assert len(words) == entries, (len(words), entries)
    out = set()

    def whole(x0, y0, z0, side):
        for z in range(z0, z0 + side):
            for y in range(y0, y0 + side):
                for x in range(x0, x0 + side):
                    out.add(index(x, y, z, grid))

    def visit(address, x0, y0, z0, size):
        w = words[address]
        h = size // 2
        next_addr = field(w, 16, address_bits)
        for o in range(8):
            ox = x0 + (o & 1) * h
            oy = y0 + ((o >> 1) & 1) * h
            oz = z0 + ((o >> 2) & 1) * h
            partial, full = bit(w, 2 * o), bit(w, 2 * o + 1)
            if full:
                whole(ox, oy, oz, h)
            elif partial:
                if h == 1:
                    out.add(index(ox, oy, oz, grid))
                else:
                    r = 0
                    for j in range(o):
                        if bit(w, 2 * j) and not bit(w, 2 * j + 1):
                            r += 1
                    visit((next_addr + r) % entries, ox, oy, oz, h)

    visit(0, 0, 0, 0, grid)
    return out


def decode_a4(words, grid: int) -> set[int]:
    """A4: bit i of word w is voxel 64w + i."""
    out = set()
    for w_index, w in enumerate(words):
        for i in range(64):
            if bit(w, i):
                out.add(64 * w_index + i)
    return out


def decode(name: str, words, grid: int, address_bits: int = 8) -> set[int]:
    words = [int(w) for w in words]
    if name == "A1":
        return decode_a1(words, grid)
    if name == "A2":
        return decode_a2(words, grid)
    if name in ("A3", "A3_scaled"):
        return decode_a3(words, grid, address_bits)
    if name == "A4":
        return decode_a4(words, grid)
    raise ValueError(name)


# --- encoders where SPEC §4 fixes every bit ------------------------------------------


def encode_a1(swept: set[int], grid: int) -> list[int]:
    """One word per voxel, ascending index; the word's fields are the coordinates."""
    k = log2(grid)
    out = []
    for v in sorted(swept):
        x, y, z = coords(v, grid)
        out.append(x | y << k | z << 2 * k)
    return out


def encode_a4(swept: set[int], grid: int) -> list[int]:
    words = [0] * (grid**3 // 64)
    for v in swept:
        words[v // 64] |= 1 << (v % 64)
    return words


def encode_a3(swept: set[int], grid: int, address_bits: int | None) -> tuple[list[int], int]:
    """Breadth-first octree from address 0; a node's children contiguous in octant
    order; full octants (and occupied voxels) full flag only, partial ones partial flag
    only; next_addr 0 for a node without children; unused entries zero. Returns
    ``(words, nodes)`` (``words`` empty when ``address_bits`` is None: count only)."""
    queue = [(0, 0, 0, grid)]  # cube of each node, in address order
    status, first_child = [], []
    head = 0
    while head < len(queue):
        x0, y0, z0, size = queue[head]
        head += 1
        h = size // 2
        s, child = 0, -1
        for o in range(8):
            ox, oy, oz = x0 + (o & 1) * h, y0 + ((o >> 1) & 1) * h, z0 + ((o >> 2) & 1) * h
            n = sum(
                1
                for z in range(oz, oz + h)
                for y in range(oy, oy + h)
                for x in range(ox, ox + h)
                if index(x, y, z, grid) in swept
            )
            if n == h**3:
                s |= 2 << 2 * o
            elif n > 0:
                s |= 1 << 2 * o
                if child < 0:
                    child = len(queue)
                queue.append((ox, oy, oz, h))
        status.append(s)
        first_child.append(max(child, 0))
    if address_bits is None:
        return [], len(queue)
    entries = 1 << address_bits
    assert len(queue) <= entries
    words = [0] * entries
    for a in range(len(queue)):
        words[a] = status[a] | first_child[a] << 16
    return words, len(queue)


def a3_reached(words, grid: int, address_bits: int) -> set[int]:
    """Entries the fault-free traversal reads (for choosing interesting bits only)."""
    entries = 1 << address_bits
    seen = set()

    def visit(address, size):
        seen.add(address)
        w = words[address]
        h = size // 2
        r = 0
        for o in range(8):
            if bit(w, 2 * o) and not bit(w, 2 * o + 1):
                if h > 1:
                    visit((field(w, 16, address_bits) + r) % entries, h)
                r += 1

    visit(0, grid)
    return seen


# --- fault effect and CEF (SPEC §5) --------------------------------------------------


def exposed_faces(critical: set[int], covered: set[int], grid: int) -> int:
    """Faces (v, d), v in ``critical``, whose neighbour v+d is not in ``covered``; a face
    on the grid boundary counts as exposed."""
    n = 0
    for v in critical:
        x, y, z = coords(v, grid)
        for dx, dy, dz in DIRECTIONS:
            nx, ny, nz = x + dx, y + dy, z + dz
            if not (0 <= nx < grid and 0 <= ny < grid and 0 <= nz < grid):
                n += 1
            elif index(nx, ny, nz, grid) not in covered:
                n += 1
    return n


@dataclass(frozen=True)
class Effect:
    critical: frozenset  # C_b = S_m \ S'_b
    added: frozenset  # A_b = S'_b \ S_m
    faulty: frozenset  # S'_b
    cef: int
    cs_volume: int


def effect(swept: set[int], faulty: set[int], grid: int) -> Effect:
    critical = swept - faulty
    added = faulty - swept
    cef = exposed_faces(critical, swept | added, grid)
    return Effect(frozenset(critical), frozenset(added), frozenset(faulty), cef, len(critical))


def flip(words, flips) -> list[int]:
    """Copy of ``words`` with every ``(address, bit)`` of ``flips`` inverted."""
    out = [int(w) for w in words]
    for address, b in flips:
        out[address] ^= 1 << b
    return out


def fault_effect(name, words, swept: set[int], grid: int, flips, address_bits: int = 8) -> Effect:
    """Flip the bits, decode naively, diff the swept space, count the CEF."""
    return effect(swept, decode(name, flip(words, flips), grid, address_bits), grid)


# --- SDC-C (SPEC §6) -------------------------------------------------------------------


def sdc(swept: set[int], faulty: set[int], obstacles: set[int]) -> bool:
    """SDC-C iff E ∩ S_m ≠ ∅ and E ∩ S'_b = ∅."""
    return bool(obstacles & swept) and not (obstacles & faulty)


def sdc_count(swept: set[int], faulty: set[int], environments) -> int:
    return sum(sdc(swept, faulty, set(e)) for e in environments)


# --- multi-cell events (SPEC §15) ----------------------------------------------------


def motion_events(n_words: int, word_width: int, interleave: int, sizes) -> list[tuple[int, int, int, list]]:
    """Every event site ``(row, column, size, flips)`` of a motion of ``n_words`` words:
    rows of I consecutive addresses, bit j of the word at address r·I + i at column
    j·I + i; a k-cell event covers columns c … c+k−1 of one row, all inside the row and
    on words that exist (the last row may be short); column col is bit col div I of the
    word at address r·I + col mod I."""
    out = []
    rows = (n_words + interleave - 1) // interleave
    columns = word_width * interleave
    for r in range(rows):
        present = min(interleave, n_words - r * interleave)
        for c in range(columns):
            for k in sizes:
                cells = list(range(c, c + k))
                if cells[-1] >= columns or any(col % interleave >= present for col in cells):
                    continue
                out.append((r, c, k, [(r * interleave + col % interleave, col // interleave) for col in cells]))
    return out


def event_id(first_row: int, row: int, column: int, size: int, word_width: int, interleave: int) -> int:
    """The event-site id convention of docs/ARCHITECTURE.md (ascending = (motion, row,
    column, size)): ((rows before + row)·B·I + column)·8 + size − 1."""
    return ((first_row + row) * word_width * interleave + column) * 8 + size - 1
