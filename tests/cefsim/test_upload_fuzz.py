"""Property-based uploads (hypothesis): URDF, OBJ, STL and zip inputs, a few hundred in
all; each is accepted or refused with a ParameterError (the API's 422) within the time
limit — never another exception (a 500), never a hang. bench/fuzz_uploads.py runs
thousands of the same examples under the child's memory and CPU limits."""

from __future__ import annotations

import time

from hypothesis import HealthCheck, given, settings

from .upload_strategies import obj_meshes, outcome, stl_meshes, uploads, urdf_texts, zip_archives
from .robot_files import arm_urdf, mesh_files, zip_bytes

# derandomized: the suite checks the same examples every run (bench/fuzz_uploads.py explores)
FUZZ = settings(max_examples=80, deadline=None, database=None, derandomize=True,
                suppress_health_check=list(HealthCheck))
LIMIT_S = 20.0  # CEF_UPLOAD_CPU_SECONDS' default


def _check(filename: str, data: bytes) -> None:
    t = time.monotonic()
    outcome(filename, data)
    assert time.monotonic() - t < LIMIT_S


@FUZZ
@given(urdf_texts())
def test_fuzzed_urdf(text):
    _check("a.zip", zip_bytes({"arm.urdf": text.encode(), **mesh_files()}))


@FUZZ
@given(obj_meshes())
def test_fuzzed_obj(mesh):
    _check("a.zip", zip_bytes({"arm.urdf": arm_urdf().encode(), **mesh_files(), "meshes/hand.obj": mesh}))


@FUZZ
@given(stl_meshes())
def test_fuzzed_stl(mesh):
    _check("a.zip", zip_bytes({"arm.urdf": arm_urdf().encode(), **mesh_files(), "meshes/fore.stl": mesh}))


@FUZZ
@given(zip_archives())
def test_fuzzed_zip(data):
    _check("a.zip", data)


@settings(max_examples=40, deadline=None, database=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(uploads())
def test_fuzzed_any_upload(upload):
    _check(*upload)


def test_found_by_the_fuzz_bench_two_coordinate_obj_vertices():
    """bench/fuzz_uploads.py found OBJ vertices of two coordinates raising ValueError (500)."""
    mesh = b"v 0 0\nv 1 0\nv 0 1\nv 1 1\nf 1 2 3\n"
    assert outcome("a.zip", zip_bytes({"arm.urdf": arm_urdf().encode(), **mesh_files(), "meshes/hand.obj": mesh})) \
        == "refused:mesh"


def test_found_by_the_fuzz_suite_a_zip_of_a_version_zipfile_cannot_read():
    """The fuzzed zips found an archive whose 'version needed to extract' is 23.5: zipfile
    raised NotImplementedError when opening it (a 500), not one of the errors read_zip
    turned into a refusal."""
    import struct

    data = bytearray(zip_bytes({"arm.urdf": arm_urdf().encode()}))
    central = data.rfind(b"PK\x01\x02")  # the central directory entry: its bytes 6-7
    struct.pack_into("<H", data, central + 6, 235)
    assert outcome("a.zip", bytes(data)) == "refused:file"
