"""Hostile robot uploads (issue 29): each with the field its 422 names and words it says."""

from __future__ import annotations

from .robot_files import arm_urdf, mesh_files, zip_bytes


def nested_urdf(depth: int = 100_000) -> bytes:
    return b'<?xml version="1.0"?><robot name="x">' + b"<a>" * depth + b"</a>" * depth + b"</robot>"


def many_elements_urdf(count: int = 100_001) -> bytes:
    return b'<?xml version="1.0"?><robot name="x">' + b"<a/>" * count + b"</robot>"


def with_origin(value: str) -> bytes:
    return zip_bytes({"arm.urdf": arm_urdf().replace('<origin xyz="0 0 0.35"', f'<origin xyz="{value}"').encode(),
                      **mesh_files()})


def arm_zip_with(text: str, meshes: dict | None = None) -> bytes:
    return zip_bytes({"arm.urdf": text.encode(), **(mesh_files() if meshes is None else meshes)})


def tab_faces_obj(n: int = 10**7) -> bytes:
    return b"v 0 0 0\nv 1 0 0\nv 0 1 0\n" + b"f\t1\t2\t3\n" * n


def filling_base(radius: float) -> bytes:
    """The arm on a spherical fixed base of ``radius`` m: at 1.2 m its keep-out box fills
    97 % of the 32³ grid (D1 fits, D4 cannot); at 5 m it fills every grid."""
    return arm_zip_with(arm_urdf(base_geometry=f'<sphere radius="{radius}"/>'))


FIXED_ONLY = arm_urdf().replace('type="continuous"', 'type="fixed"').replace('type="revolute"', 'type="fixed"') \
    .replace('type="prismatic"', 'type="fixed"')

# (what, upload bytes, filename, field, words in the message)
HOSTILE = [
    ("100,000 nested elements", nested_urdf(), "deep.urdf", "urdf", "nested 65 deep"),
    ("100,001 elements", many_elements_urdf(), "wide.urdf", "urdf", "more than 100,000 XML elements"),
    ("origin 1e308", with_origin("1e308 0 0"), "a.zip", "urdf", "joint 'elbow': <origin xyz='1e308 0 0'>"),
    ("origin nan", with_origin("nan 0 0"), "a.zip", "urdf", "<origin xyz='nan 0 0'>"),
    ("origin inf", with_origin("0 inf 0"), "a.zip", "urdf", "<origin xyz='0 inf 0'>"),
    ("origin 101 m", with_origin("101 0 0"), "a.zip", "urdf", "breaks the rule"),
    ("negative mass", arm_zip_with(arm_urdf().replace('<mass value="1"/>', '<mass value="-1"/>', 1)), "a.zip", "urdf",
     "<mass value='-1'>"),
    ("limits reversed", arm_zip_with(arm_urdf().replace('lower="-2" upper="2"', 'lower="2" upper="-2"')), "a.zip",
     "urdf", "is not ordered"),
    ("no movable joint", arm_zip_with(FIXED_ONLY), "a.zip", "joint", "no revolute, continuous or prismatic joint"),
    ("tab-separated 1e7 faces", arm_zip_with(arm_urdf(), {**mesh_files(), "meshes/hand.obj": tab_faces_obj()}),
     "a.zip", "mesh", "10,000,000 triangles"),
    ("base fills every grid", filling_base(5.0), "a.zip", "robot", "no obstacle clears the base on any grid"),
]
