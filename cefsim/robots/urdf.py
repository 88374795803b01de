"""Robots from URDF files and .zip archives (SPEC §16): safe reading, checks, robot ids.

A robot source is one URDF plus the mesh files it names. Reading one:

- XML is parsed with defusedxml and any DTD refused, so no entity (internal or external,
  XXE) is ever expanded;
- a .zip is checked from its central directory before anything is extracted (at most
  :data:`MAX_FILES` members, :data:`MAX_UNCOMPRESSED` bytes declared, no absolute or
  ``..`` paths, no links), then read member by member with the byte budget enforced on
  the bytes actually inflated (a header may lie);
- mesh references resolve inside the archive (or the URDF's folder) only; ``package://``
  resolves relative to the URDF's folder, with or without its package name;
- meshes (STL, OBJ) are read with trimesh after a cheap triangle count, at most
  :data:`MAX_TRIANGLES` in all.

Every refusal is a :class:`~cefsim.errors.ParameterError` naming the problem.

The robot id is ``urdf-`` + the first 12 hex digits of the SHA-256 of the canonical
content (:func:`canonical_content`): the URDF's bytes and the bytes of every mesh it
names, keyed by the reference as written, plus ``end_link`` when one is chosen. A URDF
file with its meshes beside it and a .zip of the same files have the same id; files
the URDF does not name do not count.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import posixpath
import re
import shutil
import stat
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from xml.parsers import expat
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from defusedxml import DefusedXmlException
from defusedxml.ElementTree import fromstring as safe_fromstring

from ..errors import ParameterError, require
from .convex import cylinder_points, hull_planes
from .model import PRISMATIC, REVOLUTE, Boxes, Capsules, Convexes, Robot, _numbers, _origin

MiB = 1 << 20
MAX_COMPRESSED = 20 * MiB
MAX_UNCOMPRESSED = 100 * MiB
MAX_FILES = 200
MAX_TRIANGLES = 10**6
MAX_XML_DEPTH = 64
MAX_XML_ELEMENTS = 10**5
MAX_LENGTH_M = 100.0  # every length and position, m (and every other number's bound)
ROBOT_ID = re.compile(r"urdf-[0-9a-f]{12}")
JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed")
GEOMETRY_TYPES = ("box", "cylinder", "sphere", "capsule", "mesh")
MESH_FORMATS = ("stl", "obj")
CANONICAL_HEADER = b"cefsim-robot/1\n"


@dataclass(frozen=True)
class Source:
    """A checked robot source held in memory.

    ``urdf`` the URDF bytes; ``urdf_dir`` its folder inside the archive (posix, ``""`` at
    the root); ``files`` every member (zip) or the mesh files read (folder), by normalized
    relative path; ``end_link`` the chosen end link or None.
    """

    urdf: bytes
    urdf_dir: str
    files: dict[str, bytes]
    end_link: str | None


def _too_big(total: int) -> ParameterError:
    return ParameterError("file", f"more than {MAX_UNCOMPRESSED // MiB} MiB uncompressed ({total} bytes or more)",
                          f"at most {MAX_UNCOMPRESSED // MiB} MiB uncompressed")


def _safe_member(name: str) -> str:
    """The normalized relative path of an archive member; refuses paths outside it."""
    clean = name.replace("\\", "/")
    norm = posixpath.normpath(clean)
    require(not clean.startswith("/") and not re.match(r"^[A-Za-z]:", clean) and norm != ".."
            and not norm.startswith("../") and "\0" not in clean,
            "file", f"archive path {name!r} points outside the archive", "relative paths inside the archive")
    return norm


def read_zip(data: bytes) -> dict[str, bytes]:
    """Members of a .zip (``data`` its bytes), checked before and while extracting."""
    require(len(data) <= MAX_COMPRESSED, "file", f"archive of {len(data)} bytes",
            f"at most {MAX_COMPRESSED // MiB} MiB compressed")
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        infos = archive.infolist()
    except (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, RuntimeError, EOFError, ValueError,
            OSError) as exc:  # NotImplementedError: a zip version or method zipfile does not read
        raise ParameterError("file", f"not a readable zip archive ({exc})", "a .zip or a .urdf file") from None
    files = [i for i in infos if not i.is_dir()]
    require(len(files) <= MAX_FILES, "file", f"{len(files)} files in the archive", f"at most {MAX_FILES} files")
    declared = sum(i.file_size for i in files)
    if declared > MAX_UNCOMPRESSED:
        raise _too_big(declared)
    names = {}
    for info in files:
        require(not stat.S_ISLNK(info.external_attr >> 16), "file", f"archive member {info.filename!r} is a link",
                "regular files")
        names[info.filename] = _safe_member(info.filename)
    out: dict[str, bytes] = {}
    total = 0
    for info in files:
        try:
            with archive.open(info) as member:
                chunks = []
                while chunk := member.read(1 << 20):
                    total += len(chunk)
                    if total > MAX_UNCOMPRESSED:  # the header understated the size
                        raise _too_big(total)
                    chunks.append(chunk)
        except (zipfile.BadZipFile, NotImplementedError, RuntimeError, OSError, EOFError) as exc:
            raise ParameterError("file", f"cannot extract {info.filename!r} ({exc})", "a well-formed zip") from None
        except Exception as exc:  # zlib.error and friends from a corrupt stream
            if isinstance(exc, ParameterError):
                raise
            raise ParameterError("file", f"cannot extract {info.filename!r} ({exc})", "a well-formed zip") from None
        out[names[info.filename]] = b"".join(chunks)
    return out


def read_source(path: str | os.PathLike, end_link: str | None = None) -> Source:
    """Read a ``.urdf`` file (meshes beside it) or a ``.zip`` archive from disk."""
    path = Path(path)
    if not path.is_file():
        raise ParameterError("robot", f"{path}: no such file", "a .urdf or .zip file")
    size = path.stat().st_size
    if path.suffix.lower() == ".zip":
        require(size <= MAX_COMPRESSED, "file", f"archive of {size} bytes", f"at most {MAX_COMPRESSED // MiB} MiB compressed")
        return source_from_zip(path.read_bytes(), end_link)
    require(size <= MAX_UNCOMPRESSED, "file", f"URDF of {size} bytes", f"at most {MAX_UNCOMPRESSED // MiB} MiB")
    urdf = path.read_bytes()
    return Source(urdf, "", _read_meshes_from_folder(urdf, path.parent), end_link)


def source_from_zip(data: bytes, end_link: str | None = None) -> Source:
    """A source from .zip bytes holding exactly one ``.urdf``."""
    files = read_zip(data)
    urdfs = sorted(n for n in files if n.lower().endswith(".urdf"))
    require(len(urdfs) == 1, "file", f"the archive holds {len(urdfs)} URDF files ({', '.join(urdfs[:5])})",
            "exactly one .urdf file")
    return Source(files[urdfs[0]], posixpath.dirname(urdfs[0]), files, end_link)


def source_from_upload(filename: str, data: bytes, end_link: str | None = None) -> Source:
    """A source from uploaded bytes: a .zip (by content) or a lone URDF (its meshes missing)."""
    if data[:4] == b"PK\x03\x04" or filename.lower().endswith(".zip"):
        return source_from_zip(data, end_link)
    require(len(data) <= MAX_COMPRESSED, "file", f"URDF of {len(data)} bytes", f"at most {MAX_COMPRESSED // MiB} MiB")
    return Source(data, "", {}, end_link)


class _Refused(Exception):
    """Raised inside expat's handlers to stop the pre-scan at once."""

    def __init__(self, error: ParameterError):
        self.error = error


def _prescan(urdf: bytes) -> None:
    """Refuse, with a streaming parse that builds nothing, XML deeper than
    :data:`MAX_XML_DEPTH`, with more than :data:`MAX_XML_ELEMENTS` elements, or with any
    DTD or entity declaration (before ElementTree builds a tree of it)."""
    parser = expat.ParserCreate()
    depth = count = 0

    def start(name, _attrs):
        nonlocal depth, count
        depth += 1
        count += 1
        if depth > MAX_XML_DEPTH:
            raise _Refused(ParameterError("urdf", f"element <{name[:40]}> is nested {depth} deep",
                                          f"XML depth at most {MAX_XML_DEPTH}"))
        if count > MAX_XML_ELEMENTS:
            raise _Refused(ParameterError("urdf", f"more than {MAX_XML_ELEMENTS:,} XML elements",
                                          f"at most {MAX_XML_ELEMENTS:,} elements"))

    def end(_name):
        nonlocal depth
        depth -= 1

    def dtd(*_args):
        raise _Refused(ParameterError("urdf", "DTDs and XML entities are refused (DTDForbidden)",
                                      "plain URDF XML without <!DOCTYPE> or entities"))

    parser.StartElementHandler, parser.EndElementHandler = start, end
    parser.StartDoctypeDeclHandler = parser.EntityDeclHandler = dtd
    try:
        parser.Parse(urdf, True)
    except _Refused as refused:
        raise refused.error from None
    except (expat.ExpatError, ValueError) as exc:
        raise ParameterError("urdf", f"not well-formed XML ({exc})", "a URDF file") from None


def parse_xml(urdf: bytes) -> ET.Element:
    """The ``<robot>`` element; refuses DTDs, entities, malformed XML, XML deeper than
    :data:`MAX_XML_DEPTH` or larger than :data:`MAX_XML_ELEMENTS` elements, and any number
    outside its rule (:func:`check_numbers`)."""
    require(isinstance(urdf, bytes) and len(urdf) <= MAX_UNCOMPRESSED, "urdf", "URDF too large",
            f"at most {MAX_UNCOMPRESSED // MiB} MiB")
    _prescan(urdf)
    try:
        root = safe_fromstring(urdf, forbid_dtd=True, forbid_entities=True, forbid_external=True)
    except DefusedXmlException as exc:
        raise ParameterError("urdf", f"DTDs and XML entities are refused ({type(exc).__name__})",
                             "plain URDF XML without <!DOCTYPE> or entities") from None
    except (ET.ParseError, ValueError) as exc:
        raise ParameterError("urdf", f"not well-formed XML ({exc})", "a URDF file") from None
    require(root.tag == "robot", "urdf", f"root element <{root.tag}>", "<robot>")
    check_numbers(root)
    return root


# --- numbers: every one finite and within its rule ---------------------------------

_LENGTHS = f"lengths and positions within ±{MAX_LENGTH_M:g} m"
_BOUNDED = f"finite numbers within ±{MAX_LENGTH_M:g}"
_SIZES = f"sizes in (0, {MAX_LENGTH_M:g}] m"
# (element tag, attribute) → (how many numbers, low, high, open low?, the rule in words)
NUMBER_RULES: dict[tuple[str, str], tuple[int, float, float, bool, str]] = {
    ("origin", "xyz"): (3, -MAX_LENGTH_M, MAX_LENGTH_M, False, _LENGTHS),
    ("origin", "rpy"): (3, -MAX_LENGTH_M, MAX_LENGTH_M, False, f"angles within ±{MAX_LENGTH_M:g} rad"),
    ("axis", "xyz"): (3, -MAX_LENGTH_M, MAX_LENGTH_M, False, _BOUNDED),
    ("limit", "lower"): (1, -MAX_LENGTH_M, MAX_LENGTH_M, False, f"joint limits within ±{MAX_LENGTH_M:g} (m or rad)"),
    ("limit", "upper"): (1, -MAX_LENGTH_M, MAX_LENGTH_M, False, f"joint limits within ±{MAX_LENGTH_M:g} (m or rad)"),
    ("limit", "effort"): (1, 0.0, 1e12, False, "finite effort >= 0"),
    ("limit", "velocity"): (1, 0.0, 1e12, False, "finite velocity >= 0"),
    ("mass", "value"): (1, 0.0, 1e12, False, "finite masses >= 0 kg"),
    ("box", "size"): (3, 0.0, MAX_LENGTH_M, True, _SIZES),
    ("cylinder", "radius"): (1, 0.0, MAX_LENGTH_M, True, _SIZES),
    ("cylinder", "length"): (1, 0.0, MAX_LENGTH_M, True, _SIZES),
    ("sphere", "radius"): (1, 0.0, MAX_LENGTH_M, True, _SIZES),
    ("capsule", "radius"): (1, 0.0, MAX_LENGTH_M, True, _SIZES),
    ("capsule", "length"): (1, 0.0, MAX_LENGTH_M, False, f"lengths in [0, {MAX_LENGTH_M:g}] m"),
    ("mesh", "scale"): (3, -MAX_LENGTH_M, MAX_LENGTH_M, False, _BOUNDED),
}
for _name in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
    NUMBER_RULES[("inertia", _name)] = (1, -1e12, 1e12, False, "finite inertia")
for _tag, _names in (("dynamics", ("damping", "friction")), ("mimic", ("multiplier", "offset")),
                     ("safety_controller", ("soft_lower_limit", "soft_upper_limit", "k_position", "k_velocity")),
                     ("calibration", ("rising", "falling"))):
    for _name in _names:
        NUMBER_RULES[(_tag, _name)] = (1, -1e12, 1e12, False, "finite numbers")


def _number_error(where: str, tag: str, attribute: str, text: str, rule: str) -> ParameterError:
    shown = text if len(text) <= 60 else text[:57] + "..."
    return ParameterError("urdf", f"{where}: <{tag} {attribute}={shown!r}> breaks the rule", rule)


def check_numbers(root: ET.Element) -> None:
    """Every number a URDF element carries (:data:`NUMBER_RULES`) is finite and within its
    stated range, and every ``<limit>`` is ordered; refusals name the element and the rule."""
    for top in root:
        where = f"{top.tag} {top.get('name')!r}" if top.get("name") is not None else f"<{top.tag}>"
        for element in top.iter():
            for attribute, text in element.attrib.items():
                rule = NUMBER_RULES.get((element.tag, attribute))
                if rule is None:
                    continue
                count, low, high, open_low, words = rule
                try:
                    values = np.array([float(v) for v in text.split()], dtype=np.float64)
                except (ValueError, OverflowError):
                    raise _number_error(where, element.tag, attribute, text, f"{count} number(s): {words}") from None
                ok = (values.shape == (count,) and bool(np.isfinite(values).all())
                      and bool(np.all(values > low if open_low else values >= low)) and bool(np.all(values <= high)))
                if not ok:
                    raise _number_error(where, element.tag, attribute, text, f"{count} number(s): {words}")
            if element.tag == "limit" and element.get("lower") is not None and element.get("upper") is not None:
                lower, upper = float(element.get("lower")), float(element.get("upper"))
                if not lower <= upper:
                    raise ParameterError("urdf", f"{where}: <limit lower={lower:g} upper={upper:g}> is not ordered",
                                         "joint limits ordered: lower <= upper")


def _mesh_refs(root: ET.Element) -> list[str]:
    refs = []
    for collision in root.iter("collision"):
        for mesh in collision.iter("mesh"):
            ref = mesh.get("filename")
            require(bool(ref), "mesh", "a <mesh> without filename", "filename=\"meshes/x.stl\"")
            refs.append(ref)
    return sorted(set(refs))


def mesh_candidates(ref: str, urdf_dir: str) -> list[str]:
    """Archive paths a mesh reference may name, in order of preference; refuses references
    outside the archive (absolute paths, ``..`` above its root, URLs)."""
    if ref.startswith("package://"):
        rest = ref[len("package://"):]
        options = [rest, rest.split("/", 1)[1] if "/" in rest else rest]
    elif ref.startswith("file://"):
        options = [ref[len("file://"):]]
    else:
        options = [ref]
    out = []
    for option in options:
        require(not option.startswith("/") and "://" not in option and "\0" not in option and "\\" not in option,
                "mesh", f"mesh {ref!r} points outside the archive", "paths relative to the URDF")
        norm = posixpath.normpath(posixpath.join(urdf_dir, option))
        require(norm != ".." and not norm.startswith("../"), "mesh", f"mesh {ref!r} points outside the archive",
                "paths relative to the URDF")
        if norm not in out:
            out.append(norm)
    return out


def _read_meshes_from_folder(urdf: bytes, folder: Path) -> dict[str, bytes]:
    root, files, total = parse_xml(urdf), {}, 0
    base = folder.resolve()
    for ref in _mesh_refs(root):
        for candidate in mesh_candidates(ref, ""):
            target = (folder / candidate).resolve()
            if target.is_file() and target.is_relative_to(base):
                if candidate not in files:
                    total += target.stat().st_size
                    if total > MAX_UNCOMPRESSED:
                        raise _too_big(total)
                    require(len(files) < MAX_FILES, "file", f"more than {MAX_FILES} mesh files", f"at most {MAX_FILES} files")
                    files[candidate] = target.read_bytes()
                break
    return files


def resolve_mesh(ref: str, source: Source) -> str:
    """The archive path of mesh ``ref``; refuses a missing mesh."""
    for candidate in mesh_candidates(ref, source.urdf_dir):
        if candidate in source.files:
            return candidate
    raise ParameterError("mesh", f"missing mesh {ref!r}", "mesh files inside the upload, relative to the URDF")


def canonical_content(source: Source) -> bytes:
    """The bytes hashed into the robot id (see the module docstring)."""
    parts = [CANONICAL_HEADER, b"urdf " + hashlib.sha256(source.urdf).hexdigest().encode() + b"\n"]
    for ref in _mesh_refs(parse_xml(source.urdf)):
        digest = hashlib.sha256(source.files[resolve_mesh(ref, source)]).hexdigest()
        parts.append(b"mesh " + json.dumps(ref).encode() + b" " + digest.encode() + b"\n")
    if source.end_link is not None:
        parts.append(b"end_link " + json.dumps(source.end_link).encode() + b"\n")
    return b"".join(parts)


def robot_id(source: Source) -> str:
    """``urdf-`` + 12 hex digits of the SHA-256 of :func:`canonical_content`."""
    return "urdf-" + hashlib.sha256(canonical_content(source)).hexdigest()[:12]


# --- meshes -------------------------------------------------------------------------


_OBJ_FACE = re.compile(rb"(?:^|[\r\n])[ \t\f\v]*f[ \t\f\v]")
_OBJ_VERTEX = re.compile(rb"(?:^|[\r\n])[ \t\f\v]*v[ \t\f\v]")
MAX_VERTICES = 3 * MAX_TRIANGLES
_STL_FACET = re.compile(rb"(?<![A-Za-z_])facet[ \t\r\n\f\v]")


def count_triangles(data: bytes, kind: str) -> int:
    """Triangles a mesh file declares, without parsing it, however it separates its fields
    (spaces, tabs, CR/LF, leading blanks): a lower bound for OBJ polygons (every ``f``
    line makes one or more), the facets of an ASCII STL, and for a binary STL the larger
    of its header's count and its body's ``facet`` words. All refuse huge files cheaply."""
    if kind == "stl":
        facets = sum(1 for _ in _STL_FACET.finditer(data))
        if data.lstrip()[:5].lower() == b"solid" and facets:
            return facets
        header = int.from_bytes(data[80:84], "little") if len(data) >= 84 else 0
        return max(header, facets)
    return sum(1 for _ in _OBJ_FACE.finditer(data))


def load_mesh_points(data: bytes, kind: str, ref: str) -> tuple[np.ndarray, int]:
    """Vertices ``(n, 3)`` m of a mesh file's triangles and its triangle count (trimesh)."""
    import trimesh  # deferred: heavy, only mesh uploads need it

    try:
        mesh = trimesh.load_mesh(io.BytesIO(data), file_type=kind, process=False)
        if isinstance(mesh, trimesh.Scene):
            mesh = mesh.to_geometry() if hasattr(mesh, "to_geometry") else mesh.dump(concatenate=True)
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    except Exception as exc:  # trimesh raises many kinds on garbage
        raise ParameterError("mesh", f"unreadable mesh {ref!r} ({type(exc).__name__}: {exc})", "STL or OBJ") from None
    require(vertices.ndim == 2 and vertices.shape[1] == 3, "mesh",
            f"unreadable mesh {ref!r} (vertices of shape {vertices.shape}, not x y z)", "STL or OBJ with 3-D vertices")
    require(len(vertices) >= 3 and np.isfinite(vertices).all(), "mesh",
            f"unreadable mesh {ref!r} (no finite vertices)", "STL or OBJ with triangles")
    if len(faces):  # pybullet collides with the hull of the vertices; faces only count
        require(faces.min() >= 0 and faces.max() < len(vertices), "mesh", f"unreadable mesh {ref!r} (bad face indices)",
                "STL or OBJ")
    return vertices, len(faces)


# --- URDF → Robot -------------------------------------------------------------------


def _float_attr(element: ET.Element, attribute: str, what: str, count: int = 1) -> np.ndarray:
    text = element.get(attribute)
    require(text is not None, "urdf", f"{what}: missing {attribute}=", f"{count} number(s)")
    try:
        values = _numbers(text)
    except ValueError:
        raise ParameterError("urdf", f"{what}: {attribute}={text!r} is not numeric", f"{count} number(s)") from None
    require(values.shape == (count,) and np.isfinite(values).all(), "urdf",
            f"{what}: {attribute}={text!r}", f"{count} finite number(s)")
    return values


def _checked_origin(element: ET.Element | None, what: str) -> np.ndarray:
    if element is not None:
        for attribute in ("xyz", "rpy"):
            if element.get(attribute) is not None:
                _float_attr(element, attribute, what, 3)
    return _origin(element)


def _tree(root: ET.Element, end_link: str | None):
    """Link order (parents first), parent/joint of each link, and the chain to the end link."""
    links = [link.get("name") for link in root.findall("link")]
    require(all(links) and len(set(links)) == len(links), "link", "links without a name or with repeated names",
            "unique link names")
    require(len(links) > 0, "link", "the URDF has no <link>", "at least two links")
    joint_of: dict[str, ET.Element] = {}
    children: dict[str, list[str]] = {name: [] for name in links}
    for joint in root.findall("joint"):
        name, kind = joint.get("name"), joint.get("type")
        require(kind in JOINT_TYPES, "joint", f"joint {name!r} has type {kind!r}", ", ".join(JOINT_TYPES))
        parent, child = joint.find("parent"), joint.find("child")
        require(parent is not None and child is not None, "joint", f"joint {name!r} lacks <parent> or <child>",
                "<parent link=…/> and <child link=…/>")
        p, c = parent.get("link"), child.get("link")
        require(p in children and c in children, "joint", f"joint {name!r} joins unknown links {p!r}, {c!r}",
                "links defined in the URDF")
        require(c not in joint_of, "joint", f"link {c!r} has two parent joints", "a tree of links")
        joint_of[c] = joint
        children[p].append(c)
    roots = [name for name in links if name not in joint_of]
    require(len(roots) == 1, "link", f"{len(roots)} root links ({', '.join(roots[:4])})", "one base link (a tree)")
    order, depth, stack = [], {roots[0]: 0}, [roots[0]]
    while stack:  # depth-first, children in document order
        name = stack.pop()
        order.append(name)
        for child in reversed(children[name]):
            depth[child] = depth[name] + 1
            stack.append(child)
    require(len(order) == len(links), "joint", "the joints form a cycle", "a tree of links")
    if end_link is None:
        deepest = max(depth.values())
        ends = [name for name in links if depth[name] == deepest]
        require(len(ends) == 1, "end_link", f"not a chain: {', '.join(ends[:4])} are all deepest",
                "name end_link, one of the deepest links")
        end_link = ends[0]
    require(end_link in depth, "end_link", f"no link {end_link!r}", "a link of the URDF")
    chain = {end_link}
    node = end_link
    while node in joint_of:
        node = joint_of[node].find("parent").get("link")
        chain.add(node)
    return order, joint_of, chain


def build_robot(name: str, source: Source, urdf_path: Path) -> Robot:
    """The :class:`Robot` of a checked source (``urdf_path``: the URDF pybullet loads)."""
    root = parse_xml(source.urdf)
    order, joint_of, chain = _tree(root, source.end_link)
    index = {link: i for i, link in enumerate(order)}
    n = len(order)
    parent = np.full(n, -1, dtype=np.int64)
    origin = np.tile(np.eye(4), (n, 1, 1))
    axis = np.zeros((n, 3))
    joint_index = np.full(n, -1, dtype=np.int64)
    joint_kind = np.full(n, REVOLUTE, dtype=np.int64)
    limits, names = [], []
    for i, link in enumerate(order[1:], start=1):
        joint = joint_of[link]
        what = f"joint {joint.get('name')!r}"
        parent[i] = index[joint.find("parent").get("link")]
        origin[i] = _checked_origin(joint.find("origin"), what)
        kind = joint.get("type")
        if kind == "fixed" or link not in chain:
            continue  # off the chain: held at zero, the link rides along with its parent
        axis_element = joint.find("axis")
        a = np.array([1.0, 0.0, 0.0]) if axis_element is None else _float_attr(axis_element, "xyz", what, 3)
        require(np.linalg.norm(a) > 1e-12, "joint", f"{what} has a zero axis", "a non-zero axis xyz")
        axis[i] = a / np.linalg.norm(a)
        joint_index[i] = len(limits)
        joint_kind[i] = PRISMATIC if kind == "prismatic" else REVOLUTE
        names.append(joint.get("name"))
        if kind == "continuous":
            limits.append((-np.pi, np.pi))
        else:
            limit = joint.find("limit")
            require(limit is not None, "joint", f"{what} ({kind}) has no <limit>", "<limit lower=… upper=…/>")
            lower, upper = (_float_attr(limit, bound, what)[0] for bound in ("lower", "upper"))
            require(lower < upper, "joint", f"{what} limits {lower} … {upper}", "lower < upper")
            limits.append((lower, upper))
    require(len(limits) > 0, "joint", "no revolute, continuous or prismatic joint on the chain to the end link",
            "at least one actuated joint")
    by_name = {link.get("name"): link for link in root.findall("link")}
    capsules, boxes, convexes = _shapes([by_name[name] for name in order], source)
    require(len(capsules.link) + len(boxes.link) + len(convexes) > 0, "collision", "the robot has no collision geometry",
            "<collision> with box, cylinder, sphere, capsule or mesh")
    robot = Robot(
        name=name,
        dof=len(limits),
        joint_limits=np.array(limits, dtype=np.float64),
        link_names=tuple(order),
        parent=parent,
        joint_origin=origin,
        joint_axis=axis,
        joint_index=joint_index,
        capsules=capsules,
        boxes=boxes,
        urdf_path=urdf_path,
        convexes=convexes,
        joint_kind=joint_kind,
        joint_names=tuple(names),
        content_sha256=hashlib.sha256(canonical_content(source)).hexdigest(),
    )
    check_runnable(robot)
    return robot


def check_runnable(robot: Robot) -> None:
    """Refuse a robot that parses but can never run a campaign: none of its collision
    geometry moves with an actuated joint (every swept space would be the base), or it does
    not fit a grid (its reach, an upper bound on how far its geometry gets from the base
    origin, is not a positive length within :data:`MAX_LENGTH_M`)."""
    moving = np.zeros(robot.n_links, dtype=bool)
    for link in range(1, robot.n_links):  # parents come first
        moving[link] = moving[robot.parent[link]] or robot.joint_index[link] >= 0
    carried = robot.geometry_links()
    require(bool(moving[carried].any()), "joint",
            "no collision geometry moves: every link with geometry is held fixed to the base",
            "at least one movable joint carrying collision geometry")
    reach = robot.reach_m
    require(np.isfinite(reach) and 0 < reach <= MAX_LENGTH_M, "robot",
            f"the robot reaches {reach:.3g} m from its base origin, which no grid can hold",
            f"a reach in (0, {MAX_LENGTH_M:g}] m (the grid is a cube of side 2·reach)")


def _positive(element: ET.Element, attribute: str, what: str, count: int = 1, allow_zero: bool = False) -> np.ndarray:
    values = _float_attr(element, attribute, what, count)
    require(bool(np.all(values >= 0 if allow_zero else values > 0)), "geometry", f"{what}: {attribute}={values.tolist()}",
            "positive sizes")
    return values


def _shapes(links: list[ET.Element], source: Source | None) -> tuple[Capsules, Boxes, Convexes]:
    """Collision geometry of the URDF ``<link>`` elements, in link order."""
    cap_link, p0, p1, radius, box_link, box_pose, half = [], [], [], [], [], [], []
    cvx_link, cvx_vertices, cvx_normals, cvx_offsets = [], [], [], []
    triangles = 0
    for index, link in enumerate(links):
        for collision in link.findall("collision"):
            what = f"link {link.get('name')!r}"
            pose = _checked_origin(collision.find("origin"), what)
            geometry = collision.find("geometry")
            require(geometry is not None and len(geometry) == 1, "geometry", f"{what}: <collision> without one <geometry> shape",
                    ", ".join(GEOMETRY_TYPES))
            shape = geometry[0]
            tag = shape.tag
            require(tag in GEOMETRY_TYPES, "geometry", f"{what}: unsupported collision geometry <{tag}>",
                    ", ".join(GEOMETRY_TYPES))
            if tag in ("capsule", "sphere"):
                length = _positive(shape, "length", what, allow_zero=True)[0] if tag == "capsule" else 0.0
                ax = pose[:3, 2] * (length / 2.0)
                cap_link.append(index)
                p0.append(pose[:3, 3] - ax)
                p1.append(pose[:3, 3] + ax)
                radius.append(_positive(shape, "radius", what)[0])
            elif tag == "box":
                box_link.append(index)
                box_pose.append(pose)
                half.append(_positive(shape, "size", what, 3) / 2.0)
            else:
                if tag == "cylinder":
                    local = cylinder_points(_positive(shape, "radius", what)[0], _positive(shape, "length", what)[0])
                else:
                    local, count = _mesh_points(shape, source, what)
                    triangles += count
                    require(triangles <= MAX_TRIANGLES, "mesh", f"more than {MAX_TRIANGLES:,} triangles in all",
                            f"at most {MAX_TRIANGLES:,} triangles")
                points = local @ pose[:3, :3].T + pose[:3, 3]
                try:
                    vertices, normals, offsets = hull_planes(points)
                except ValueError as exc:
                    raise ParameterError("mesh", f"{what}: {exc}", "a mesh that spans a solid or a plane") from None
                cvx_link.append(index)
                cvx_vertices.append(vertices)
                cvx_normals.append(normals)
                cvx_offsets.append(offsets)
    capsules = Capsules(
        np.array(cap_link, dtype=np.int64), np.array(p0).reshape(-1, 3), np.array(p1).reshape(-1, 3), np.array(radius)
    )
    boxes = Boxes(np.array(box_link, dtype=np.int64), np.array(box_pose).reshape(-1, 4, 4), np.array(half).reshape(-1, 3))
    if not cvx_link:
        return capsules, boxes, Convexes.empty()
    convexes = Convexes(
        link=np.array(cvx_link, dtype=np.int64),
        vertex_ptr=np.concatenate([[0], np.cumsum([len(v) for v in cvx_vertices])]).astype(np.int64),
        vertices=np.ascontiguousarray(np.concatenate(cvx_vertices)),
        plane_ptr=np.concatenate([[0], np.cumsum([len(v) for v in cvx_normals])]).astype(np.int64),
        normals=np.ascontiguousarray(np.concatenate(cvx_normals)),
        offsets=np.ascontiguousarray(np.concatenate(cvx_offsets)),
    )
    return capsules, boxes, convexes


def _mesh_points(shape: ET.Element, source: Source, what: str) -> tuple[np.ndarray, int]:
    ref = shape.get("filename")
    kind = posixpath.splitext(ref or "")[1].lower().lstrip(".")
    require(kind in MESH_FORMATS, "mesh", f"{what}: mesh {ref!r} is not STL or OBJ", "STL or OBJ files")
    data = source.files[resolve_mesh(ref, source)]
    declared = count_triangles(data, kind)
    require(declared <= MAX_TRIANGLES, "mesh", f"{what}: mesh {ref!r} has {declared:,} triangles",
            f"at most {MAX_TRIANGLES:,} triangles")
    if kind == "obj":
        vertices = sum(1 for _ in _OBJ_VERTEX.finditer(data))
        require(vertices <= MAX_VERTICES, "mesh", f"{what}: mesh {ref!r} has {vertices:,} vertices",
                f"at most {MAX_VERTICES:,} vertices")
    points, count = load_mesh_points(data, kind, ref)
    scale = np.ones(3) if shape.get("scale") is None else _float_attr(shape, "scale", what, 3)
    points = points * scale
    far = float(np.abs(points).max()) if len(points) else 0.0
    require(far <= MAX_LENGTH_M, "mesh", f"{what}: mesh {ref!r} reaches {far:.3g} m from its link frame",
            f"vertices (times scale) within ±{MAX_LENGTH_M:g} m")
    return points, count


# --- unpacking for pybullet -----------------------------------------------------------


def unpack(source: Source, folder: Path) -> Path:
    """Write the URDF (mesh references rewritten to the resolved paths) and its meshes under
    ``folder`` (created atomically; reused when present); return the URDF path pybullet loads."""
    urdf_path = folder / "robot.urdf"
    if urdf_path.is_file():
        return urdf_path
    root = parse_xml(source.urdf)
    for link in root.findall("link"):
        for visual in link.findall("visual"):  # looks only; their files need not be shipped
            link.remove(visual)
    used: set[str] = set()
    for element in root.iter("mesh"):
        resolved = resolve_mesh(element.get("filename"), source)
        element.set("filename", resolved)
        used.add(resolved)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}."))
    try:
        for name in used:
            target = tmp / name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(source.files[name])
        (tmp / "robot.urdf").write_bytes(ET.tostring(root, encoding="utf-8", xml_declaration=True))
        try:
            os.rename(tmp, folder)
        except OSError:
            if not urdf_path.is_file():  # not another process's identical copy: a real error
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return urdf_path
