"""Parse and check an upload (URDF, meshes, zip) in a child process with limits (SPEC §16).

The API never parses an upload itself: :func:`check_upload` starts
``python -m services.robots.sandbox MEMORY CPU`` with the upload on stdin. The child
sets its own limits first thing (``RLIMIT_AS`` = ``CEF_UPLOAD_MEMORY_BYTES``,
``RLIMIT_CPU`` = ``CEF_UPLOAD_CPU_SECONDS``), runs cefsim's checks
(:func:`cefsim.robots.urdf.source_from_upload`, ``build_robot``,
:func:`cefsim.reachability.robot_facts` and ``check_facts``) and writes one JSON line:
``{"summary": ..., "facts": ...}`` or ``{"error": {field, message, allowed}}``. The
parent waits at most ``CEF_UPLOAD_WALL_SECONDS`` and kills it after that. A child that
runs out of memory, CPU time or wall-clock time, or dies by a signal, is a
``ParameterError`` (422) saying which limit: the upload is at fault, never the API.

The API's memory holds only the upload's bytes (at most 20 MiB) and the child's answer.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading

from cefsim.errors import ParameterError

# Child environment: one thread for every native library, so the address-space limit
# counts memory, not thread stacks.
_THREADS = {name: "1" for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")}
MEMORY_EXIT = 75  # the child's exit status after a MemoryError it caught
_slots: threading.BoundedSemaphore | None = None
_slots_lock = threading.Lock()


class Busy(Exception):
    """``CEF_UPLOAD_CONCURRENCY`` checks are running and none ended within the wall limit
    (the API answers 503 with Retry-After: not the upload's fault)."""


def _slot(concurrency: int) -> threading.BoundedSemaphore:
    global _slots
    with _slots_lock:
        if _slots is None:
            _slots = threading.BoundedSemaphore(concurrency)
        return _slots


def _limits_text(memory: int, cpu: float, wall: float) -> str:
    return (f"checking an upload may use {memory // (1 << 20)} MiB of memory (CEF_UPLOAD_MEMORY_BYTES), "
            f"{cpu:g} s of CPU (CEF_UPLOAD_CPU_SECONDS) and {wall:g} s (CEF_UPLOAD_WALL_SECONDS)")


def check_upload(filename: str, data: bytes, end_link: str | None, *, memory: int, cpu: float, wall: float,
                 concurrency: int = 2) -> dict:
    """``{"summary", "facts"}`` of an upload, checked in a limited child; raises
    ``ParameterError`` for any refusal, including a limit the check ran into. At most
    ``concurrency`` children run at once per process (so N uploads cannot take N times
    the memory limit); a caller that waits longer than ``wall`` for a slot gets :class:`Busy`."""
    slots = _slot(concurrency)
    if not slots.acquire(timeout=wall):
        raise Busy(f"{concurrency} uploads are being checked (CEF_UPLOAD_CONCURRENCY)")
    try:
        return _check(filename, data, end_link, memory=memory, cpu=cpu, wall=wall)
    finally:
        slots.release()


def _check(filename: str, data: bytes, end_link: str | None, *, memory: int, cpu: float, wall: float) -> dict:
    header = json.dumps({"filename": filename, "end_link": end_link}).encode() + b"\n"
    env = {**os.environ, **_THREADS, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    allowed = _limits_text(memory, cpu, wall)
    try:
        done = subprocess.run([sys.executable, "-m", "services.robots.sandbox", str(int(memory)), str(float(cpu))],
                              input=header + data, capture_output=True, timeout=wall, env=env, check=False)
    except subprocess.TimeoutExpired:
        raise ParameterError("file", f"checking the upload took longer than {wall:g} s", allowed) from None
    for line in reversed(done.stdout.splitlines()):
        try:
            answer = json.loads(line)
        except ValueError:
            continue
        if isinstance(answer, dict) and "error" in answer:
            error = answer["error"]
            raise ParameterError(str(error.get("field", "file")), str(error.get("message", "refused")), error.get("allowed"))
        if isinstance(answer, dict) and "summary" in answer:
            return answer
        if isinstance(answer, dict) and "internal" in answer:
            raise RuntimeError(f"the upload check raised {answer['internal']}")
    code = done.returncode
    if code == MEMORY_EXIT:
        raise ParameterError("file", "checking the upload needed more memory than its limit", allowed)
    if code < 0:
        name = signal.Signals(-code).name if -code in signal.Signals._value2member_map_ else str(-code)
        what = {"SIGXCPU": "more CPU time than its limit", "SIGKILL": "more CPU time or memory than its limit",
                "SIGSEGV": "more memory than its limit (or crashed the parser)"}.get(name, "a crash of the parser")
        raise ParameterError("file", f"checking the upload was stopped by {name}: it needed {what}", allowed)
    raise ParameterError("file", f"checking the upload failed (exit status {code})", allowed)


def inspect_upload(filename: str, data: bytes, end_link: str | None) -> dict:
    """What the child computes (cefsim only): ``{"summary", "facts"}`` of an upload, or
    ``ParameterError``. The fuzz tests and ``bench/fuzz_uploads.py`` call it too."""
    from pathlib import Path

    from cefsim.reachability import check_facts, robot_facts
    from cefsim.robots import robot_summary
    from cefsim.robots.urdf import build_robot, robot_id, source_from_upload

    source = source_from_upload(filename, data, end_link)
    robot = build_robot(robot_id(source), source, Path())
    facts = robot_facts(robot, source)
    check_facts(facts)
    return {"summary": robot_summary(robot), "facts": facts}


def _child(memory: int, cpu: float) -> int:
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (memory, memory))
    seconds = max(1, int(cpu))
    resource.setrlimit(resource.RLIMIT_CPU, (seconds, seconds + 2))
    raw = sys.stdin.buffer.read()
    newline = raw.index(b"\n")
    header, data = json.loads(raw[:newline]), raw[newline + 1:]
    del raw
    try:
        from cefsim.errors import ParameterError as Refusal

        try:
            answer = inspect_upload(header["filename"], data, header["end_link"])
        except Refusal as exc:
            answer = {"error": {"field": exc.field, "message": exc.message, "allowed": exc.allowed}}
        except RecursionError:
            answer = {"error": {"field": "file", "message": "the upload nests too deeply to check", "allowed": None}}
        except MemoryError:
            raise
        except Exception as exc:  # a bug in a check, not a refusal: the API answers 500
            answer = {"internal": f"{type(exc).__name__}: {str(exc)[:300]}"}
    except MemoryError:
        return MEMORY_EXIT
    sys.stdout.write(json.dumps(answer) + "\n")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(_child(int(sys.argv[1]), float(sys.argv[2])))
