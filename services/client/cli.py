"""``cef``: the command line of the campaign service client."""

from __future__ import annotations

import argparse
import json
import sys

import httpx

from .api import CefClient, CefError


def _print(obj) -> None:
    print(json.dumps(obj, indent=2))


def _summary(status: dict) -> str:
    p = status["progress"]
    line = (f"{status['id']}  {status['status']:<9}  phase {status['phase']:<7}  "
            f"phase1 {p['phase1']['done']}/{p['phase1']['total']}{' (reused)' if p['phase1']['reused'] else ''}  "
            f"phase2 {p['phase2']['done']}/{p['phase2']['total']}  {100 * p['fraction']:.0f}%")
    return line + (f"\n  error: {status['error']}" if status.get("error") else "")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cef", description="Client of the CEF campaign service.")
    parser.add_argument("--url", help="service URL (default $CEF_URL or http://127.0.0.1:8000)")
    parser.add_argument("--key", help="API key sent as Authorization: Bearer (default $CEF_API_KEY, then $CEF_DATA_DIR/api-key)")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("submit", help="submit a campaign spec (SPEC §10 JSON file, - for stdin)")
    p.add_argument("spec")
    p.add_argument("--watch", action="store_true", help="then show progress until it finishes")
    p = sub.add_parser("list", help="list campaigns, newest first")
    p.add_argument("--limit", type=int, default=50)
    p.add_argument("--offset", type=int, default=0)
    for name, text in (("status", "show a campaign"), ("watch", "progress bar until it finishes"),
                       ("cancel", "cancel a queued or running campaign"),
                       ("delete", "delete a finished, failed or cancelled campaign and the results only it uses")):
        sub.add_parser(name, help=text).add_argument("id")
    p = sub.add_parser("report", help="print report.json, a slice of it, or report.html")
    p.add_argument("id")
    p.add_argument("--part", choices=["cef-groups", "sdc", "fit", "sil", "mitigation"])
    p.add_argument("--html", action="store_true")
    p = sub.add_parser("placement", help="placement map for a protected-memory budget")
    p.add_argument("id")
    p.add_argument("--budget", type=float, required=True, help="fraction of bits (≤ 1) or a number of bits")
    p.add_argument("--heuristic", default="cef")
    p.add_argument("--density")
    p.add_argument("--csv", action="store_true")
    p = sub.add_parser("download", help="download bundle files")
    p.add_argument("id")
    p.add_argument("name", nargs="?")
    p.add_argument("--all", action="store_true")
    p.add_argument("--out", default=".")
    return parser


def run(args: argparse.Namespace, client: CefClient) -> int:
    if args.command == "submit":
        with (sys.stdin if args.spec == "-" else open(args.spec)) as fh:
            spec = json.load(fh)
        status = client.submit(spec)
        print(status["id"])
        if args.watch:
            status = client.watch(status["id"])
            print(_summary(status))
            return 0 if status["status"] == "succeeded" else 1
    elif args.command == "list":
        page = client.list(args.limit, args.offset)
        for status in page["items"]:
            print(_summary(status))
        print(f"({len(page['items'])} of {page['total']})")
    elif args.command == "status":
        print(_summary(client.status(args.id)))
    elif args.command == "watch":
        status = client.watch(args.id)
        print(_summary(status))
        return 0 if status["status"] == "succeeded" else 1
    elif args.command == "cancel":
        print(_summary(client.cancel(args.id)))
    elif args.command == "delete":
        client.delete(args.id)
        print(f"deleted {args.id}")
    elif args.command == "report":
        if args.html:
            sys.stdout.write(client.report(args.id, "report.html"))
        else:
            _print(client.report(args.id, args.part or "report.json"))
    elif args.command == "placement":
        result = client.placement(args.id, args.budget, args.heuristic, density=args.density, csv=args.csv)
        sys.stdout.write(result) if args.csv else _print(result)
    elif args.command == "download":
        if args.all == bool(args.name):
            raise SystemExit("cef download: give a file NAME or --all")
        paths = client.download_all(args.id, args.out) if args.all else [client.download(args.id, args.name, args.out)]
        for path in paths:
            print(path)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        with CefClient(args.url, args.key) as client:
            return run(args, client)
    except CefError as exc:
        print(f"cef: {exc}", file=sys.stderr)
        return 2
    except (OSError, httpx.HTTPError) as exc:  # connection refused, unreadable spec file, ...
        print(f"cef: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
