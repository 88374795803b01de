"""Write the regression fixtures of small campaigns: report.json, the bundle's other files
themselves (``fixtures/files/<sha256><suffix>``, shared by content key), and per fixture
the SHA-256 of each file with the versions of the writers that made those bytes.

Run only when a change deliberately alters results, and say so in the commit:
    PYTHONPATH=. .venv/bin/python tests/regression/make_fixtures.py [NAME ...]
(names: only those fixtures; default every one). Run it in the locked install
(requirements/lock.txt); the writer versions it records say which bytes the test may
also compare exactly.
"""

from __future__ import annotations

import gzip
import hashlib
import json
from pathlib import Path

HERE = Path(__file__).parent
FIXTURES = HERE / "fixtures"
FILES = FIXTURES / "files"  # the recorded bundle files, named by the SHA-256 of their bytes


def _spec(robot: str, accelerator: str, mode: str, grid: int = 16, motions: int = 96, count: int = 30,
          fault_model: dict | None = None) -> dict:  # fmt: skip
    spec = {
        "robot": robot,
        "accelerator": accelerator,
        "motion_set": {"poses": 64, "motions": motions, "grid": grid, "seed": 1},
        "environments": {"densities": ["D1", "D3"], "count": count, "seed": 2},
        "mode": mode,
        "seed": 3,
    }
    return spec if fault_model is None else spec | {"fault_model": fault_model}


def _mcu(interleave: int, sizes: dict | None = None) -> dict:
    return {"kind": "mcu", "sizes": sizes or {"1": 0.9, "2": 0.08, "3": 0.02}, "interleave": interleave}


# Every accelerator in every mode on jaco2 at G=16; the other robots and G=32 once each.
SPECS = {
    f"jaco2-{acc}-{mode}": _spec("jaco2", acc, mode)
    for acc in ("A1", "A2", "A3", "A3_scaled", "A4")
    for mode in ("exhaustive", "cef-aware", "uniform")
} | {
    "al5d-A2-cef-aware-g32": _spec("al5d", "A2", "cef-aware", grid=32),
    "puma761-A1-cef-aware": _spec("puma761", "A1", "cef-aware", motions=48),
    "puma761-A4-exhaustive": _spec("puma761", "A4", "exhaustive", motions=48),
} | {  # multi-cell upsets (SPEC §15): every event kernel, interleaves 1–4, sizes up to 8
    "jaco2-A1-mcu-i1": _spec("jaco2", "A1", "cef-aware", fault_model=_mcu(1)),
    "jaco2-A2-mcu-i2": _spec("jaco2", "A2", "cef-aware", fault_model=_mcu(2)),
    "jaco2-A2-mcu-i4": _spec("jaco2", "A2", "cef-aware", fault_model=_mcu(4)),
    "jaco2-A2-mcu-wide-i2": _spec("jaco2", "A2", "cef-aware", fault_model=_mcu(2, {"1": 0.7, "5": 0.2, "8": 0.1})),
    "jaco2-A3-mcu-i2": _spec("jaco2", "A3", "cef-aware", fault_model=_mcu(2)),
    "jaco2-A4-mcu-i4": _spec("jaco2", "A4", "cef-aware", fault_model=_mcu(4)),
    "jaco2-A4-mcu-wide-i1": _spec("jaco2", "A4", "cef-aware", fault_model=_mcu(1, {"1": 0.7, "5": 0.2, "8": 0.1})),
}


def bundle_digests(files: dict[str, bytes]) -> dict[str, str]:
    """SHA-256 of each bundle file."""
    return {name: hashlib.sha256(data).hexdigest() for name, data in sorted(files.items())}


def writer_versions() -> dict[str, str]:
    """The libraries whose versions decide a bundle file's bytes (not its content): pyarrow
    writes the Parquet files (its version is in their footer), numpy the npz members."""
    import numpy
    import pyarrow

    return {"pyarrow": pyarrow.__version__, "numpy": numpy.__version__}


def writer_of(name: str) -> str | None:
    """The library in :func:`writer_versions` whose bytes ``name`` is, if any."""
    return {".parquet": "pyarrow", ".npz": "numpy"}.get(Path(name).suffix)


def recorded_file(name: str, digest: str) -> Path:
    return FILES / f"{digest}{Path(name).suffix}"


def run(spec: dict) -> dict[str, bytes]:
    """The bundle of ``spec`` without report.html (figures are slow and not numbers)."""
    from cefsim.campaign import bundle_files
    from cefsim.local_executor import run_campaign
    from cefsim.spec import parse_spec

    report, results = run_campaign(parse_spec(spec))
    files = bundle_files(results, report)
    del files["report.html"]
    return files


def main(names: list[str]) -> None:
    unknown = sorted(set(names) - set(SPECS))
    if unknown:
        raise SystemExit(f"unknown fixtures {unknown}; known: {sorted(SPECS)}")
    FILES.mkdir(parents=True, exist_ok=True)
    for name in names or SPECS:
        files = run(SPECS[name])
        del files["checksums.json"]  # derived from the others: the test checks it against them
        digests = bundle_digests(files)
        (FIXTURES / f"{name}.report.json.gz").write_bytes(gzip.compress(files["report.json"], mtime=0))
        for file, data in files.items():
            if file != "report.json":
                recorded_file(file, digests[file]).write_bytes(data)
        record = {"writers": writer_versions(), "sha256": digests}
        (FIXTURES / f"{name}.digests.json").write_text(json.dumps(record, indent=1) + "\n")
        print(name, len(files["report.json"]))


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
