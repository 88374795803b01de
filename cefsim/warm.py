"""Compile the numba kernels into numba's on-disk cache ahead of the first campaign.

    python -m cefsim.warm            # a few minutes on a fresh install, seconds once cached

The kernels are ``cache=True``: the first process that calls one compiles it (tens of
seconds per accelerator, minutes for the mcu event kernels) and every later process
loads it. A container image runs this at build time (``Dockerfile``) so a fresh worker
does not spend its first campaign compiling; the test suite starts it beside the tests
(``tests/conftest.py``) so the second core compiles kernels the tests reach later.

It runs tiny campaigns (G = 8, 32 motions, 20 environments) of every accelerator: the
mcu ones first (single-bit kernels come with them), in the three modes, with and without
interleaving, so each kernel's signatures are the ones real campaigns use; A2 first.
"""

from __future__ import annotations

import argparse
import sys
import time

from .spec import parse_spec

# A2 first: its mcu kernels are the longest compile (76 s cold) and the suite's first mcu
# tests (test_ecc, test_faults) reach them; test_cost's mcu campaign runs last (after_warm)
ACCELERATORS = ("A2", "A1", "A3", "A3_scaled", "A4")
MCU = {"kind": "mcu", "sizes": {"1": 0.9, "2": 0.08, "3": 0.02}}


def warm_specs():
    """The campaigns whose runs compile every kernel, most expensive compiles first."""
    base = {"robot": "jaco2", "motion_set": {"poses": 16, "motions": 32, "grid": 8, "seed": 1},
            "environments": {"densities": ["D1"], "count": 20, "seed": 2}}
    for interleave, mode in ((2, "cef-aware"), (1, "exhaustive")):
        for acc in ACCELERATORS:
            yield parse_spec({**base, "accelerator": acc, "mode": mode,
                              "fault_model": {**MCU, "interleave": interleave}})
    for acc in ACCELERATORS:
        yield parse_spec({**base, "accelerator": acc, "mode": "uniform"})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m cefsim.warm", description=__doc__.splitlines()[0])
    p.add_argument("--quiet", action="store_true", help="print nothing")
    p.add_argument("--progress", metavar="FILE",
                   help="append a line per campaign done (accelerator, mode, fault model, interleave), then 'done'")
    args = p.parse_args(argv)
    from .local_executor import run_campaign  # deferred: --help and --progress parsing stay fast

    start = time.perf_counter()
    for spec in warm_specs():
        t = time.perf_counter()
        run_campaign(spec)
        kind = spec.fault_model.kind
        if not args.quiet:
            print(f"{spec.accelerator:9} {spec.mode:10} {kind:6} {time.perf_counter() - t:6.1f} s", flush=True)
        _progress(args.progress, f"{spec.accelerator} {spec.mode} {kind} {spec.fault_model.interleave}")
    if not args.quiet:
        print(f"kernels cached in {time.perf_counter() - start:.1f} s")
    _progress(args.progress, "done")
    return 0


def _progress(path: str | None, line: str) -> None:
    if path:
        with open(path, "a") as f:
            f.write(line + "\n")


if __name__ == "__main__":
    sys.exit(main())
