"""``cefsim`` — the simulator in process (SPEC §12).

    cefsim run SPEC.json --out DIR
    cefsim estimate SPEC.json
    cefsim motion-set --robot R --poses P --motions M --grid G --seed S --out FILE
    cefsim environments --robot R --grid G --density D --count N --seed S --out FILE
    cefsim phase1 --motion-set FILE --accelerator A --out DIR

Bad input exits with status 2 and one line naming the field and the allowed range.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from .cost import MAX_SHARDS, SHARD_MOTIONS
from .errors import CefsimError

CACHE_ENV = "CEFSIM_CACHE_DIR"


class _Bars:
    """One tqdm bar per stage, on stderr; silent when stderr is not a terminal and quiet."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.bars = {}

    def __call__(self, stage: str, done: int, total: int) -> None:
        if self.quiet:
            return
        from tqdm import tqdm

        bar = self.bars.get(stage)
        if bar is None:
            bar = self.bars[stage] = tqdm(total=total, desc=stage, unit="", leave=True, file=sys.stderr)
        bar.total = total
        bar.n = done
        bar.refresh()
        if done >= total:
            bar.close()

    def stage(self, name: str):
        return lambda done, total: self(name, done, total)


def _store(args):
    from .store import ArtifactStore

    if args.no_cache:
        return None
    root = args.cache or os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "cefsim"
    return ArtifactStore(Path(root))


def cmd_run(args) -> int:
    from .campaign import run_campaign
    from .spec import parse_spec

    spec = parse_spec(_read_spec(args.spec))
    report, _ = run_campaign(spec, args.out, store=_store(args), n_shards=args.shards, progress=_Bars(args.quiet))
    _print_summary(report, args.out)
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
    print(f"bundle written to {out}")


def cmd_motion_set(args) -> int:
    from .motion_set import generate_motion_set

    bars = _Bars(args.quiet)
    ms = generate_motion_set(args.robot, args.poses, args.motions, args.grid, args.seed, progress=bars.stage("motion set"))
    ms.save(args.out)
    sizes = ms.swept_indptr[1:] - ms.swept_indptr[:-1]
    print(f"{ms.n_motions} motions, {len(ms.poses)} poses, G={ms.grid}, reach {ms.reach_m:.3f} m, "
          f"voxels per motion mean {sizes.mean():.1f} max {sizes.max()} → {args.out}")
    return 0


def cmd_environments(args) -> int:
    from .environments import generate_environments

    bars = _Bars(args.quiet)
    density = args.density if args.density.upper().startswith("D") else float(args.density)
    envs = generate_environments(args.robot, args.grid, density, args.count, args.seed, progress=bars.stage("environments"))
    envs.save(args.out)
    print(f"{envs.n_environments} environments, target {envs.target_percent:g} %, "
          f"achieved {envs.density_percent:.3f} % → {args.out}")
    return 0


def cmd_phase1(args) -> int:
    from .accelerators import encode_image
    from .motion_set import MotionSet
    from .phase1 import phase1_summary, run_phase1, write_bits_parquet

    bars = _Bars(args.quiet)
    ms = MotionSet.load(args.motion_set)
    image = encode_image(args.accelerator, ms, progress=bars.stage("image"))
    result = run_phase1(image, ms, progress=bars.stage("phase 1"))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    image.save(out / f"image-{args.accelerator}.npz")
    write_bits_parquet(out / f"bits-{args.accelerator}.parquet", result, image, None)
    summary = phase1_summary(result)
    (out / f"phase1-{args.accelerator}.json").write_text(json.dumps(summary, sort_keys=True, indent=2) + "\n")
    print(f"{args.accelerator}: {result.fault_sites:,} fault sites, {len(result.site):,} with CEF or CS > 0 → {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cefsim", description=__doc__.split("\n\n")[0])
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a whole campaign and write the SPEC §11 bundle")
    run.add_argument("spec", help="campaign spec JSON (SPEC §10)")
    run.add_argument("--out", required=True, help="bundle folder")
    run.add_argument("--shards", type=int, default=1, help="motion shards per phase (results do not change)")
    run.add_argument("--cache", help=f"artifact cache folder (default ${CACHE_ENV} or ~/.cache/cefsim)")
    run.add_argument("--no-cache", action="store_true", help="build every artifact afresh")
    run.set_defaults(func=cmd_run)

    est = sub.add_parser("estimate", help="predicted cost of a campaign (SPEC §13), JSON on stdout; runs nothing")
    est.add_argument("spec", help="campaign spec JSON (SPEC §10)")
    est.add_argument("--layout", choices=("sharded", "whole"), default="sharded",
                     help="peak bytes of the biggest shard's process (default) or of the whole campaign in one process")
    est.add_argument("--shard-motions", type=int, default=SHARD_MOTIONS, help="target motions per shard (CEF_SHARD_MOTIONS)")
    est.add_argument("--max-shards", type=int, default=MAX_SHARDS, help="shards per phase at most (CEF_MAX_SHARDS)")
    est.set_defaults(func=cmd_estimate)

    ms = sub.add_parser("motion-set", help="build a motion set (motion_set.npz)")
    ms.add_argument("--robot", required=True)
    ms.add_argument("--poses", type=int, required=True)
    ms.add_argument("--motions", type=int, required=True)
    ms.add_argument("--grid", type=int, default=32)
    ms.add_argument("--seed", type=int, default=1)
    ms.add_argument("--out", required=True)
    ms.set_defaults(func=cmd_motion_set)

    env = sub.add_parser("environments", help="build obstacle environments (environments-<density>.npz)")
    env.add_argument("--robot", required=True)
    env.add_argument("--grid", type=int, default=32)
    env.add_argument("--density", required=True, help="D1..D4 or a percent")
    env.add_argument("--count", type=int, required=True)
    env.add_argument("--seed", type=int, default=2)
    env.add_argument("--out", required=True)
    env.set_defaults(func=cmd_environments)

    p1 = sub.add_parser("phase1", help="Phase 1: CEF of every stored bit")
    p1.add_argument("--motion-set", required=True)
    p1.add_argument("--accelerator", required=True)
    p1.add_argument("--out", required=True)
    p1.set_defaults(func=cmd_phase1)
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
