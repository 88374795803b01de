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
    p = sub.add_parser("robot", help="upload or list robots (SPEC §16)")
    robot_sub = p.add_subparsers(dest="robot_command", required=True)
    upload = robot_sub.add_parser("upload", help="upload a .urdf or a .zip with its meshes; prints the id")
    upload.add_argument("file")
    upload.add_argument("--end-link", help="end link of the chain (default: the deepest link)")
    robot_sub.add_parser("list", help="built-in robots and this key's uploads")
    p = sub.add_parser("download", help="download bundle files")
    p.add_argument("id")
    p.add_argument("name", nargs="?")
    p.add_argument("--all", action="store_true")
    p.add_argument("--out", default=".")
    _add_study_commands(sub)
    return parser


def _add_study_commands(sub) -> None:
    study = sub.add_parser("study", help="studies (SPEC §14): submit, status, watch, cancel, list, report")
    ssub = study.add_subparsers(dest="study_command", required=True)
    p = ssub.add_parser("submit", help="submit a study spec (JSON file, - for stdin)")
    p.add_argument("spec")
    p.add_argument("--watch", action="store_true", help="then show progress until it finishes")
    for name, text in (("status", "show a study and its campaigns"), ("watch", "progress until it finishes"),
                       ("cancel", "cancel a study and its campaigns")):
        ssub.add_parser(name, help=text).add_argument("id")
    p = ssub.add_parser("list", help="list studies, newest first")
    p.add_argument("--limit", type=int, default=50)
    p.add_argument("--offset", type=int, default=0)
    p = ssub.add_parser("report", help="download report.json, report.html and table.csv (or print one)")
    p.add_argument("id")
    p.add_argument("--out", help="folder for the three files (default: print report.json)")
    p.add_argument("--file", choices=["report.json", "report.html", "table.csv"], default="report.json",
                   help="the file to print when --out is not given")


def _study_summary(status: dict) -> str:
    p = status["progress"]
    lines = [f"{status['id']}  {status['status']:<9}  {status['name']}  {p['succeeded']}/{p['campaigns']} campaigns "
             f"succeeded  {100 * p['fraction']:.0f}%"]
    for c in status.get("campaigns", []):
        values = " ".join(f"{k}={v}" for k, v in c["axis_values"].items())
        lines.append(f"  {c['campaign_id']}  {c['status']:<9} {c['phase']:<7} {values}{'  (reused)' if c['reused'] else ''}")
    if status.get("error"):
        lines.append(f"  error: {status['error']}")
    return "\n".join(lines)


def run_study(args: argparse.Namespace, client: CefClient) -> int:
    from pathlib import Path

    command = args.study_command
    if command == "submit":
        with (sys.stdin if args.spec == "-" else open(args.spec)) as fh:
            spec = json.load(fh)
        status = client.study_submit(spec)
        print(status["id"])
        if not args.watch:
            return 0
        command, args.id = "watch", status["id"]
    if command == "watch":
        status = client.study_watch(args.id)
        print(_study_summary(status))
        return 0 if status["status"] == "succeeded" else 1
    if command == "status":
        print(_study_summary(client.study_status(args.id)))
    elif command == "cancel":
        print(_study_summary(client.study_cancel(args.id)))
    elif command == "list":
        page = client.study_list(args.limit, args.offset)
        for status in page["items"]:
            print(_study_summary(status))
        print(f"({len(page['items'])} of {page['total']})")
    elif command == "report":
        if args.out is None:
            sys.stdout.buffer.write(client.study_report(args.id, args.file))
            sys.stdout.flush()
            return 0
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        for name in ("report.json", "report.html", "table.csv"):
            (out / name).write_bytes(client.study_report(args.id, name))
            print(out / name)
    return 0


def run(args: argparse.Namespace, client: CefClient) -> int:
    if args.command == "study":
        return run_study(args, client)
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
    elif args.command == "robot" and args.robot_command == "upload":
        robot = client.upload_robot(args.file, args.end_link)
        print(robot["id"])
        print(f"dof {robot['dof']}  joints {' '.join(robot['joints'])}  reach {robot['reach_m']:.3f} m", file=sys.stderr)
    elif args.command == "robot":
        for robot in client.robots()["items"]:
            kind = "built-in" if robot["builtin"] else robot.get("filename", "")
            print(f"{robot['id']}\t{robot['dof']} DOF\treach {robot['reach_m']:.3f} m\t{kind}")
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
