"""Hypothesis strategies of robot uploads (URDF, OBJ, STL, zip), hostile and not, and the
property every one must satisfy: accepted with facts, or a ParameterError — never another
exception, never over the time or memory limit. Shared by tests/cefsim/test_upload_fuzz.py
(a few hundred examples) and bench/fuzz_uploads.py (thousands)."""

from __future__ import annotations

import io
import struct
import zipfile

from hypothesis import strategies as st

from .robot_files import arm_urdf, mesh_files

SEPARATORS = st.sampled_from([" ", "\t", "  ", " \t", "\f", "\v", "\r"])
NUMBER_TEXT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(-2, 2).map(lambda x: f"{x:.4g}"),
    st.sampled_from(["1e308", "-1e308", "nan", "inf", "-inf", "1e-320", "0", "-0", "", "x", "1,2", "0x10", "1e999",
                     "  3  ", "\t1"]),
)


def _triple(draw) -> str:
    return " ".join(draw(NUMBER_TEXT) for _ in range(draw(st.integers(1, 4))))


@st.composite
def urdf_texts(draw) -> str:
    """The test arm with a few of its numbers, joint types, shapes or structure replaced."""
    text = arm_urdf(base_geometry=draw(st.sampled_from([None, '<sphere radius="0.1"/>', '<sphere radius="3"/>',
                                                         '<box size="0.2 0.2 0.1"/>', '<cylinder radius="0.1" length="0.1"/>'])))
    replacements = [
        ('xyz="0 0 0.35"', lambda: f'xyz="{_triple(draw)}"'),
        ('rpy="1.5707963267948966 0 0.3"', lambda: f'rpy="{_triple(draw)}"'),
        ('lower="-2" upper="2"', lambda: f'lower="{draw(NUMBER_TEXT)}" upper="{draw(NUMBER_TEXT)}"'),
        ('<mass value="1"/>', lambda: f'<mass value="{draw(NUMBER_TEXT)}"/>'),
        ('radius="0.04" length="0.3"', lambda: f'radius="{draw(NUMBER_TEXT)}" length="{draw(NUMBER_TEXT)}"'),
        ('size="0.01 0.01 0.04"', lambda: f'size="{_triple(draw)}"'),
        ('scale="0.5 1 2"', lambda: f'scale="{_triple(draw)}"'),
        ('<axis xyz="0 1 1"/>', lambda: f'<axis xyz="{_triple(draw)}"/>'),
        ('type="revolute"', lambda: f'type="{draw(st.sampled_from(["fixed", "floating", "planar", "", "revolute"]))}"'),
        ('type="continuous"', lambda: f'type="{draw(st.sampled_from(["fixed", "continuous", "prismatic"]))}"'),
        ('<parent link="fore"/>', lambda: f'<parent link="{draw(st.sampled_from(["hand", "nope", "fore", "base"]))}"/>'),
        ('<link name="frame_only"/>', lambda: draw(st.sampled_from(['', '<link name="frame_only"/><link name="frame_only"/>',
                                                                    '<link name="frame_only">' + "<a>" * 70 + "</a>" * 70 + "</link>"]))),
        ('filename="meshes/fore.stl"', lambda: f'filename="{draw(st.sampled_from(["meshes/fore.stl", "../fore.stl", "/etc/passwd", "file:///etc/passwd", "package://x/meshes/fore.stl", "meshes/none.stl", "meshes/hand.obj", "http://x/y.stl"]))}"'),
    ]
    for old, new in draw(st.lists(st.sampled_from(replacements), max_size=4, unique_by=lambda r: r[0])):
        text = text.replace(old, new(), 1)
    if draw(st.booleans()):  # byte-level damage: truncate or splice junk
        cut = draw(st.integers(0, len(text)))
        text = text[:cut] + draw(st.sampled_from(["", "<", "&x;", "<!DOCTYPE r [<!ENTITY x 'y'>]>", "\0", "]]>"])) + text[cut:]
    return text


@st.composite
def obj_meshes(draw) -> bytes:
    sep = draw(SEPARATORS)
    n = draw(st.integers(0, 12))
    lines = [f"v{sep}{draw(NUMBER_TEXT)}{sep}{draw(NUMBER_TEXT)}{sep}{draw(NUMBER_TEXT)}" for _ in range(n)]
    for _ in range(draw(st.integers(0, 12))):
        idx = [str(draw(st.integers(-3, n + 2))) for _ in range(draw(st.integers(1, 5)))]
        lines.append("f" + sep + sep.join(idx))
    lines += draw(st.lists(st.sampled_from(["vn 0 0 1", "# c", "o x", "mtllib a.mtl", "usemtl m", "s 1", "", "g",
                                            "vt 0 0", "f 1//1 2//1 3//1", "f 1/1 2/2 3/3"]), max_size=4))
    order = draw(st.permutations(lines)) if len(lines) < 20 else lines
    return draw(st.sampled_from(["\n", "\r\n", "\r"])).join(order).encode()


@st.composite
def stl_meshes(draw) -> bytes:
    n = draw(st.integers(0, 8))
    if draw(st.booleans()):  # ASCII
        sep = draw(SEPARATORS)
        facets = "".join(
            f"facet{sep}normal 0 0 1\nouter loop\n" + "".join(f"vertex{sep}{_triple(draw)}\n" for _ in range(3))
            + "endloop\nendfacet\n" for _ in range(n))
        return f"{draw(st.sampled_from(['solid x', '  solid', 'solid', 'SOLID y', 'x']))}\n{facets}endsolid\n".encode()
    declared = draw(st.one_of(st.just(n), st.integers(0, 2**32 - 1)))
    body = b"".join(struct.pack("<12fH", *[draw(st.floats(-1, 1, width=32)) for _ in range(12)], 0) for _ in range(n))
    return draw(st.sampled_from([b"\0" * 80, b"solid binary".ljust(80)])) + struct.pack("<I", declared) + body


@st.composite
def zip_archives(draw) -> bytes:
    """A zip of the arm and meshes (fuzzed meshes, hostile names, links, junk members,
    damaged bytes)."""
    meshes = mesh_files()
    if draw(st.booleans()):
        meshes["meshes/hand.obj"] = draw(obj_meshes())
    if draw(st.booleans()):
        meshes["meshes/fore.stl"] = draw(stl_meshes())
    files = {"arm.urdf": draw(urdf_texts()).encode() if draw(st.booleans()) else arm_urdf().encode(), **meshes}
    for name in draw(st.lists(st.sampled_from(["../evil", "/abs", "C:/x", "a\\..\\..\\b", "dir/", "x\0y", "ok.txt",
                                                "second.urdf", "meshes/../../up"]), max_size=2, unique=True)):
        files[name] = b"junk"
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", draw(st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED]))) as z:
        for name, data in files.items():
            info = zipfile.ZipInfo(name)
            if draw(st.integers(0, 9)) == 0:
                info.external_attr = 0o120777 << 16  # a symlink
            z.writestr(info, data)
    data = buffer.getvalue()
    if draw(st.integers(0, 4)) == 0:  # damage a byte or truncate
        at = draw(st.integers(0, len(data) - 1))
        data = data[:at] + bytes([data[at] ^ 0xFF]) + data[at + 1:] if draw(st.booleans()) else data[:at]
    return data


def uploads():
    """(filename, bytes) of every kind: a lone URDF, a fuzzed URDF with its meshes, zips
    whose OBJ or STL mesh is fuzzed, fuzzed zips."""
    from .robot_files import zip_bytes

    lone = urdf_texts().map(lambda t: ("arm.urdf", t.encode()))
    urdf = urdf_texts().map(lambda t: ("a.zip", zip_bytes({"arm.urdf": t.encode(), **mesh_files()})))
    obj = obj_meshes().map(lambda m: ("a.zip", zip_bytes({"arm.urdf": arm_urdf().encode(), **mesh_files(),
                                                           "meshes/hand.obj": m})))
    stl = stl_meshes().map(lambda m: ("a.zip", zip_bytes({"arm.urdf": arm_urdf().encode(), **mesh_files(),
                                                           "meshes/fore.stl": m})))
    return st.one_of(lone, urdf, obj, stl, zip_archives().map(lambda z: ("a.zip", z)))


def outcome(filename: str, data: bytes) -> str:
    """``accepted`` or ``refused:<field>`` of an upload checked in process (what the child
    runs); any other exception propagates (a bug: the API would answer 500)."""
    from cefsim.errors import ParameterError
    from services.robots.sandbox import inspect_upload

    try:
        inspect_upload(filename, data, None)
    except ParameterError as exc:
        return f"refused:{exc.field}"
    return "accepted"
