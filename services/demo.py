"""``python -m services.demo`` (``make demo``): the embedded service end to end.

Starts cef-api and cef-worker on the embedded default (SQLite database and SQLite
broker under ./.cef, no Redis), submits a small campaign over HTTP, shows its progress,
prints the FIT/SIL summary per density and downloads the bundle, then stops both.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .client import CefClient
from .launcher import LocalService

DEMO_SPEC = {
    "robot": "jaco2",
    "accelerator": "A2",
    "motion_set": {"poses": 512, "motions": 1024, "grid": 32, "seed": 1},
    "environments": {"densities": ["D1", "D2", "D3", "D4"], "count": 1000, "seed": 2},
    "mode": "cef-aware",
}


def print_summary(report: dict) -> None:
    print(f"\n{report['spec']['robot']} / {report['spec']['accelerator']}: "
          f"{report['fault_sites']:,} fault sites, |bits_CDM| = {report['bits_cdm']:,}")
    print(f"{'density':>8} {'achieved %':>10} {'P(SDC)':>10} {'FIT':>12} {'FIT 95% CI':>25} {'SIL':>4} {'FI runs':>10}")
    for label, d in report["densities"].items():
        fit = d["fit"]
        ci = f"[{fit['ci_low']:.4g}, {fit['ci_high']:.4g}]"
        print(f"{label:>8} {d.get('density_percent', float('nan')):>10.2f} {d['p_sdc']['estimate']:>10.3g} "
              f"{fit['estimate']:>12.4g} {ci:>25} {d['sil']:>4} {d['fi_runs']:>10,}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.demo", description=__doc__)
    parser.add_argument("--data-dir", default=".cef", help="embedded database, broker and bundle (default ./.cef)")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--spec", type=Path, help="a campaign spec (SPEC §10) to run instead of the demo's "
                        "(jaco2 × A2, 1,024 motions at G = 32, D1–D4 × 1,000 environments)")
    args = parser.parse_args(argv)
    spec = DEMO_SPEC if args.spec is None else json.loads(args.spec.read_text())
    data = Path(args.data_dir).resolve()
    env = {"CEF_DATA_DIR": str(data), "CEF_DATABASE_URL": "", "CEF_BROKER_URL": ""}
    print(f"starting cef-api and {args.workers} cef-worker on the embedded default in {data} ...")
    with LocalService(env, workers=args.workers, log_dir=data / "logs") as service, CefClient(service.url, data_dir=data) as client:
        print(f"API at {service.url}/v1 (OpenAPI: {service.url}/v1/openapi.json, dashboard: {service.url}/), "
              f"healthy: {client.health()}")
        print(f"API key: {data / 'api-key'} (cef reads it with CEF_DATA_DIR={data})")
        campaign = client.submit(spec)
        print(f"submitted campaign {campaign['id']}")
        status = client.watch(campaign["id"], timeout=900)
        if status["status"] != "succeeded":
            print(f"campaign {status['status']}: {status.get('error')}", file=sys.stderr)
            return 1
        print_summary(client.report(campaign["id"]))
        out = data / f"campaign-{campaign['id']}"
        client.download_all(campaign["id"], out)
        print(f"\nreport: {out / 'report.html'}")
        print(f"bundle: {out} (also kept in the database {data / 'cef.sqlite'})")
    print("stopped cef-api and cef-worker")
    return 0


if __name__ == "__main__":
    sys.exit(main())
