"""Write the regression fixtures: report.json and bundle digests of small campaigns.

Run only when a change deliberately alters results, and say so in the commit:
    PYTHONPATH=. .venv/bin/python tests/regression/make_fixtures.py
"""

from __future__ import annotations

import gzip
import hashlib
import json
from pathlib import Path

HERE = Path(__file__).parent
FIXTURES = HERE / "fixtures"


def _spec(robot: str, accelerator: str, mode: str, grid: int = 16, motions: int = 96, count: int = 30) -> dict:
    return {
        "robot": robot,
        "accelerator": accelerator,
        "motion_set": {"poses": 64, "motions": motions, "grid": grid, "seed": 1},
        "environments": {"densities": ["D1", "D3"], "count": count, "seed": 2},
        "mode": mode,
        "seed": 3,
    }


# Every accelerator in every mode on jaco2 at G=16; the other robots and G=32 once each.
SPECS = {
    f"jaco2-{acc}-{mode}": _spec("jaco2", acc, mode)
    for acc in ("A1", "A2", "A3", "A3_scaled", "A4")
    for mode in ("exhaustive", "cef-aware", "uniform")
} | {
    "al5d-A2-cef-aware-g32": _spec("al5d", "A2", "cef-aware", grid=32),
    "puma761-A1-cef-aware": _spec("puma761", "A1", "cef-aware", motions=48),
    "puma761-A4-exhaustive": _spec("puma761", "A4", "exhaustive", motions=48),
}


def bundle_digests(files: dict[str, bytes]) -> dict[str, str]:
    """SHA-256 of each bundle file."""
    return {name: hashlib.sha256(data).hexdigest() for name, data in sorted(files.items())}


def run(spec: dict) -> dict[str, bytes]:
    """The bundle of ``spec`` without report.html (figures are slow and not numbers)."""
    from cefsim.campaign import bundle_files, run_campaign
    from cefsim.spec import parse_spec

    report, results = run_campaign(parse_spec(spec))
    files = bundle_files(results, report)
    del files["report.html"]
    return files


def main() -> None:
    FIXTURES.mkdir(exist_ok=True)
    for name, spec in SPECS.items():
        files = run(spec)
        (FIXTURES / f"{name}.report.json.gz").write_bytes(gzip.compress(files["report.json"], mtime=0))
        (FIXTURES / f"{name}.digests.json").write_text(json.dumps(bundle_digests(files), indent=1) + "\n")
        print(name, len(files["report.json"]))


if __name__ == "__main__":
    main()
