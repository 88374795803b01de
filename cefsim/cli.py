"""``cefsim`` — the simulator in process (SPEC §12).

    cefsim run SPEC.json --out DIR
    cefsim estimate SPEC.json
    cefsim motion-set --robot R --poses P --motions M --grid G --seed S --out FILE
    cefsim environments --robot R --grid G --density D --count N --seed S --out FILE
    cefsim phase1 --motion-set FILE --accelerator A --out DIR
    cefsim study STUDY.json --out DIR
    cefsim robot check FILE.urdf|FILE.zip
    cefsim graph [--format mermaid|dot]

``--robot`` takes a built-in name, or a URDF/.zip file (SPEC §16).

Bad input exits with status 2 and one line naming the field and the allowed range.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from .cost import MAX_SHARDS, SHARD_MOTIONS
from .errors import CefsimError

CACHE_ENV = "CEFSIM_CACHE_DIR"


class _Bars:
    """Progress of each stage on stderr: a tqdm bar per stage on a terminal; otherwise (a
    log file, CI) one line per stage when it finishes, ``<stage>: <total> done in <s> s``,
    so a log gets 3 + 2 x densities lines whatever the campaign's size. Nothing if quiet."""

    def __init__(self, quiet: bool, stream=None):
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.live = self.stream.isatty()
        self.bars = {}
        self.finished: set[str] = set()
        self.since = time.monotonic()  # a stage starts where the one before it ended

    def __call__(self, stage: str, done: int, total: int) -> None:
        if self.quiet or stage in self.finished:
            return
        if not self.live:
            if done >= total:
                self.finished.add(stage)
                now = time.monotonic()
                print(f"{stage}: {total:,} done in {now - self.since:.1f} s", file=self.stream, flush=True)
                self.since = now
            return
        from tqdm import tqdm  # deferred: only a terminal's progress bars need it

        bar = self.bars.get(stage)
        if bar is None:
            # unit_scale: rates of millions of sites per second read "185M/s".
            bar = self.bars[stage] = tqdm(total=total, desc=stage, unit="", unit_scale=True, leave=True,
                                          file=self.stream, dynamic_ncols=True)
        bar.total = total
        bar.n = done
        bar.refresh()
        if done >= total:
            self.finished.add(stage)
            bar.close()

    def stage(self, name: str):
        return lambda done, total: self(name, done, total)


def _robot(value: str, end_link: str | None = None) -> str:
    """A ``--robot`` value as a robot name: a built-in or id as given, a file registered."""
    if value.lower().endswith((".urdf", ".zip")) or Path(value).is_file():
        from .robots import register_robot_file

        return register_robot_file(value, end_link).name
    return value


def cmd_robot_check(args) -> int:
    from .robots import register_robot_file, robot_summary

    summary = robot_summary(register_robot_file(args.file, args.end_link))
    print(f"id      {summary['id']}")
    print(f"dof     {summary['dof']}")
    print(f"joints  {' '.join(summary['joints'])}")
    print(f"links   {' '.join(summary['links'])}")
    print(f"reach   {summary['reach_m']:.3f} m")
    return 0


def _store(args):
    from .store import ArtifactStore

    if args.no_cache:
        return None
    root = args.cache or os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "cefsim"
    return ArtifactStore(Path(root))


def cmd_run(args) -> int:
    from .local_executor import run_campaign
    from .spec import parse_spec

    data = _read_spec(args.spec)
    if args.robot:
        robot = _robot(args.robot, args.end_link)
        if isinstance(data, dict) and data.get("robot") in (None, robot):
            data = {**data, "robot": robot}
        elif isinstance(data, dict):
            raise CefsimError(f"robot: the spec names {data.get('robot')!r} but --robot {args.robot} is {robot}")
    spec = parse_spec(data)
    report, _ = run_campaign(spec, args.out, store=_store(args), n_shards=args.shards, progress=_Bars(args.quiet))
    _print_summary(report, args.out)
    return 0


def cmd_study(args) -> int:
    from .study import expand_study
    from .local_executor import run_study

    try:
        data = json.loads(Path(args.study).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CefsimError(f"study: cannot read {args.study}: {exc}") from None
    study = expand_study(data)
    run_study(study, args.out, store=_store(args), n_shards=args.shards, progress=_Bars(args.quiet))
    print(f"{len(study.campaigns)} campaigns ({len(study.unique)} distinct); study report written to {args.out}")
    return 0


def cmd_estimate(args) -> int:
    from . import cost
    from .spec import parse_spec

    spec = parse_spec(_read_spec(args.spec))
    est = cost.estimate(spec, layout=args.layout, shard_motions=args.shard_motions, max_shards=args.max_shards)
    print(json.dumps(est.to_dict(), indent=2, sort_keys=True))
    return 0


def _read_spec(path: str) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CefsimError(f"spec: cannot read {path}: {exc}") from None


def _print_summary(report: dict, out: str) -> None:
    print(f"fault sites {report['fault_sites']:,}  bits_CDM {report['bits_cdm']:,}")
    for label, d in report["densities"].items():
        p, fit = d["p_sdc"], d["fit"]
        print(
            f"{label:>5}: P(SDC-C) {p['estimate']:.3e} [{p['ci_low']:.3e}, {p['ci_high']:.3e}]  "
            f"FIT {fit['estimate']:.4g} [{fit['ci_low']:.4g}, {fit['ci_high']:.4g}]  "
            f"SIL {d['sil']}  FI runs {d['fi_runs']:,}"
        )
        if (m := d.get("mcu")) is not None:  # SPEC §15: the headline above is the MCU FIT
            single, ecc = m["single_bit"]["fit"], m["ecc"]
            print(f"       MCU I={m['fault_model']['interleave']}: single-bit FIT {single['estimate']:.4g}  "
                  f"DUE FIT {m['due']['fit']:.4g}  SEC-DED SDC FIT {ecc['without_interleaving']['sdc_fit']['estimate']:.4g}"
                  f" (I={ecc['with_interleaving']['interleave']}: {ecc['with_interleaving']['sdc_fit']['estimate']:.4g})")
    print(f"bundle written to {out}")


def cmd_motion_set(args) -> int:
    from .motion_set import generate_motion_set

    bars = _Bars(args.quiet)
    ms = generate_motion_set(_robot(args.robot, args.end_link), args.poses, args.motions, args.grid, args.seed, progress=bars.stage("motion set"))
    ms.save(args.out)
    sizes = ms.swept_indptr[1:] - ms.swept_indptr[:-1]
    print(f"{ms.n_motions} motions, {len(ms.poses)} poses, G={ms.grid}, reach {ms.reach_m:.3f} m, "
          f"voxels per motion mean {sizes.mean():.1f} max {sizes.max()} → {args.out}")
    return 0


def cmd_environments(args) -> int:
    from .environments import generate_environments

    bars = _Bars(args.quiet)
    density = args.density if args.density.upper().startswith("D") else float(args.density)
    envs = generate_environments(_robot(args.robot, args.end_link), args.grid, density, args.count, args.seed, progress=bars.stage("environments"))
    envs.save(args.out)
    print(f"{envs.n_environments} environments, target {envs.target_percent:g} %, "
          f"achieved {envs.density_percent:.3f} % → {args.out}")
    return 0


def cmd_phase1(args) -> int:
    """Phase 1 motion range by motion range: the bits file is written and the CEF groups
    summed part by part, so memory follows one part, not the whole image (PUMA 761 × A1:
    6·10⁸ fault sites, ~10 GB of rows)."""
    from .accelerators import encode_image
    from .motion_set import MotionSet
    from .phase1 import PHASE1_BATCH, BitsParquetWriter, Phase1Summary, phase1_summary, run_phase1

    bars = _Bars(args.quiet)
    ms = MotionSet.load(args.motion_set)
    image = encode_image(args.accelerator, ms, progress=bars.stage("image"), address_bits=args.address_bits)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    image.save(out / f"image-{args.accelerator}.npz")
    writer = BitsParquetWriter(out / f"bits-{args.accelerator}.parquet", image)
    summary, step = None, bars.stage("phase 1")
    for start in range(0, ms.n_motions, PHASE1_BATCH):
        part = run_phase1(image, ms, start, min(ms.n_motions, start + PHASE1_BATCH))
        writer.write(part)
        summary = Phase1Summary.of(part) if summary is None else summary + Phase1Summary.of(part)
        del part
        step(min(ms.n_motions, start + PHASE1_BATCH), ms.n_motions)
    writer.close()
    doc = phase1_summary(summary)
    (out / f"phase1-{args.accelerator}.json").write_text(json.dumps(doc, sort_keys=True, indent=2) + "\n")
    print(f"{args.accelerator}: {doc['fault_sites']:,} fault sites, {doc['rows']:,} with CEF or CS > 0 → {out}")
    return 0


def _step_label(kind, sep: str) -> str:
    """A step's declaration in a few lines: unit (row kind), shard rule, work, artifact."""
    unit = f"row ({kind.row})" if kind.row else kind.unit
    lines = [kind.name, f"unit {unit}, shard {kind.shard}", f"waits {kind.waits}"]
    if kind.compute:
        lines.append(f"compute {kind.compute}")
    if kind.makes:
        lines.append(f"makes {kind.makes}")
    if kind.merge:
        lines.append(f"merge {kind.merge.split(':')[0]}")
    return sep.join(lines)


def graph_text(fmt: str = "mermaid") -> str:
    """The campaign graph of :data:`cefsim.steps.STEPS` as a Mermaid flowchart or a
    Graphviz digraph: one node per step kind (row steps as rounded boxes), one edge per
    declared transition, in declaration order (the same text for the same graph)."""
    from .steps import STEPS

    if fmt == "mermaid":
        out = ["flowchart TD"]
        for kind in STEPS:
            label = _step_label(kind, "<br/>").replace('"', "'")
            out.append(f'    {kind.name}("{label}")' if kind.row else f'    {kind.name}["{label}"]')
        out += [f"    {kind.name} --> {target}" for kind in STEPS for target in kind.next]
    elif fmt == "dot":
        out = ["digraph campaign {", "    node [shape=box, fontname=Helvetica];"]
        for kind in STEPS:
            label = _step_label(kind, "\\n").replace('"', "'")
            style = ', style=rounded' if kind.row else ""
            out.append(f'    {kind.name} [label="{label}"{style}];')
        out += [f"    {kind.name} -> {target};" for kind in STEPS for target in kind.next]
        out.append("}")
    else:
        raise CefsimError(f"format: {fmt!r} is not one of mermaid, dot")
    return "\n".join(out) + "\n"


def cmd_graph(args) -> int:
    sys.stdout.write(graph_text(args.format))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cefsim", description=__doc__.split("\n\n")[0])
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a whole campaign and write the SPEC §11 bundle")
    run.add_argument("spec", help="campaign spec JSON (SPEC §10)")
    run.add_argument("--out", required=True, help="bundle folder")
    run.add_argument("--shards", type=int, default=None, help="motion shards per phase (default: as the service shards; results do not change)")
    run.add_argument("--cache", help=f"artifact cache folder (default ${CACHE_ENV} or ~/.cache/cefsim)")
    run.add_argument("--no-cache", action="store_true", help="build every artifact afresh")
    run.add_argument("--robot", help="URDF or .zip of the spec's urdf-… robot (SPEC §16)")
    run.add_argument("--end-link", help="end link of the --robot file's chain (default: the deepest link)")
    run.set_defaults(func=cmd_run)

    st = sub.add_parser("study", help="run a study (SPEC §14) and write report.json, report.html, table.csv")
    st.add_argument("study", help="study spec JSON (SPEC §14)")
    st.add_argument("--out", required=True, help="study folder")
    st.add_argument("--shards", type=int, default=None, help="motion shards per phase (default: as the service shards; results do not change)")
    st.add_argument("--cache", help=f"artifact cache folder (default ${CACHE_ENV} or ~/.cache/cefsim)")
    st.add_argument("--no-cache", action="store_true", help="build every artifact afresh")
    st.set_defaults(func=cmd_study)
    est = sub.add_parser("estimate", help="predicted cost of a campaign (SPEC §13), JSON on stdout; runs nothing")
    est.add_argument("spec", help="campaign spec JSON (SPEC §10)")
    est.add_argument("--layout", choices=("sharded", "whole"), default="sharded",
                     help="peak bytes of the busiest process of the sharded data path (default: how the steps run) "
                          "or of every row in one process (the former layout)")
    est.add_argument("--shard-motions", type=int, default=SHARD_MOTIONS, help="target motions per shard (CEF_SHARD_MOTIONS)")
    est.add_argument("--max-shards", type=int, default=MAX_SHARDS, help="shards per phase at most (CEF_MAX_SHARDS)")
    est.set_defaults(func=cmd_estimate)

    ms = sub.add_parser("motion-set", help="build a motion set (motion_set.npz)")
    ms.add_argument("--robot", required=True, help="built-in name, or a .urdf/.zip file")
    ms.add_argument("--end-link", help="end link of a URDF's chain (default: the deepest link)")
    ms.add_argument("--poses", type=int, required=True)
    ms.add_argument("--motions", type=int, required=True)
    ms.add_argument("--grid", type=int, default=32)
    ms.add_argument("--seed", type=int, default=1)
    ms.add_argument("--out", required=True)
    ms.set_defaults(func=cmd_motion_set)

    env = sub.add_parser("environments", help="build obstacle environments (environments-<density>.npz)")
    env.add_argument("--robot", required=True, help="built-in name, or a .urdf/.zip file")
    env.add_argument("--end-link", help="end link of a URDF's chain (default: the deepest link)")
    env.add_argument("--grid", type=int, default=32)
    env.add_argument("--density", required=True, help="D1..D4 or a percent")
    env.add_argument("--count", type=int, required=True)
    env.add_argument("--seed", type=int, default=2)
    env.add_argument("--out", required=True)
    env.set_defaults(func=cmd_environments)

    p1 = sub.add_parser("phase1", help="Phase 1: CEF of every stored bit")
    p1.add_argument("--motion-set", required=True)
    p1.add_argument("--accelerator", required=True)
    p1.add_argument("--address-bits", type=int, default=None,
                    help="A3 / A3_scaled address width a, 8 to 16 (accelerator_options.address_bits; default 8)")
    p1.add_argument("--out", required=True)
    p1.set_defaults(func=cmd_phase1)

    robot = sub.add_parser("robot", help="robots from URDF (SPEC §16)")
    robot_sub = robot.add_subparsers(dest="robot_command", required=True)
    check = robot_sub.add_parser("check", help="check a .urdf or .zip and print id, DOF, joints, links, reach")
    check.add_argument("file")
    check.add_argument("--end-link", help="end link of the chain (default: the deepest link)")
    check.set_defaults(func=cmd_robot_check)

    graph = sub.add_parser("graph", help="print the campaign graph (cefsim.steps) as a Mermaid flowchart or Graphviz dot")
    graph.add_argument("--format", choices=("mermaid", "dot"), default="mermaid")
    graph.set_defaults(func=cmd_graph)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except CefsimError as exc:
        print(f"cefsim: error: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, IsADirectoryError) as exc:
        print(f"cefsim: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
