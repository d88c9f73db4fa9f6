"""Command line of the benchmarks: ``python -m benchmarks quality|report``.

Examples::

    python -m benchmarks quality --preset default --jobs 2
    python -m benchmarks quality --preset default --grid all/clean --grid blob,table,kc_spot/noise1,noise2
    python -m benchmarks quality --preset default --scheduler local --jobs 2     # a Dask LocalCluster
    python -m benchmarks quality --preset default --scheduler tcp://HOST:8786    # an existing Dask cluster
    python -m benchmarks report
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from dhsp_lite.config import INIT_KINDS
from dhsp_lite.evaluation.conditions import CONDITIONS, available_shapes

#: The docs folder of the repository (results/ and RESULTS.md).
DOCS = Path(__file__).resolve().parents[1] / "docs"


def _names(text: str, allowed: list[str], what: str) -> list[str]:
    if text.strip() == "all":
        return list(allowed)
    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in allowed]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown {what} {', '.join(bad)}: choose from {', '.join(allowed)}")
    return names


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m benchmarks``."""
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    q = sub.add_parser("quality", help="run the quality benchmark (appends to OUT/results/quality.jsonl)")
    q.add_argument("--preset", default="default", help="ci, default or paper")
    q.add_argument("--init", default=None, choices=INIT_KINDS,
                   help="3D prior start (default: the preset's); another start is kept under the preset name "
                        "'<preset>[prior3d.init=...]'")
    q.add_argument("--set", action="append", default=[], metavar="STAGE.FIELD=VALUE",
                   help="one changed setting (an ablation), e.g. prior2d.max_move=off; repeatable; records are "
                        "kept under the preset name '<preset>[STAGE.FIELD=VALUE;...]'")
    q.add_argument("--shapes", default="all", help="comma-separated shapes, or 'all' (data_gen + shared meshes)")
    q.add_argument("--conditions", default="clean", help=f"comma-separated, or 'all': {', '.join(CONDITIONS)}")
    q.add_argument("--grid", action="append", default=[], metavar="SHAPES/CONDITIONS",
                   help="a shapes/conditions grid; repeat to queue several (overrides --shapes/--conditions)")
    q.add_argument("--methods", default="all", help="comma-separated methods, or 'all'")
    q.add_argument("--jobs", type=int, default=1,
                   help="worker processes, one case each (of the local pool, or of --scheduler local)")
    q.add_argument("--scheduler", default=None, metavar="local|tcp://HOST:8786",
                   help="run the cases on Dask (extra 'dask'): 'local' starts a LocalCluster of --jobs workers, "
                        "an address sends every case to that cluster's workers; default: this machine's process "
                        "pool (or this process with --jobs 1)")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--same-machine", action="store_true",
                   help="rerun the methods whose records were made on another CPU model or with other torch kernels "
                        "(or name none)")
    q.add_argument("--rerun", action="store_true",
                   help="run the asked methods again where records exist (the report keeps the newest)")
    q.add_argument("--no-texture", action="store_true",
                   help="geometry only: skip the hybrid's texture stage (and its texture scores)")
    q.add_argument("--out", default=str(DOCS), help="folder holding results/ (and RESULTS.md)")
    q.add_argument("--keep-meshes", default=None, metavar="DIR",
                   help="also write every method's mesh of every case run to DIR/<preset>/seed<N>/ (NPZ), so that "
                        "a later pass can be scored without fitting again (e.g. ~/.cache/dhsp-lite/meshes)")
    r = sub.add_parser("report", help="write OUT/RESULTS.md and the plots from OUT/results/quality.jsonl")
    r.add_argument("--out", default=str(DOCS))
    r.add_argument("--preset", default=None, help="only results of this preset (default: the most common)")
    m = sub.add_parser("relabel", help="a preset's setting changed: move the records made under the old value to "
                                       "'<preset>[SETTING=OLD]' and those of '<preset>[SETTING=NEW]' to '<preset>'")
    m.add_argument("--file", default=None, help="the results file (default: OUT/results/quality.jsonl)")
    m.add_argument("--out", default=str(DOCS))
    m.add_argument("--preset", required=True, help="the base preset whose setting changed (e.g. default)")
    m.add_argument("--setting", required=True, help="stage.field, e.g. prior2d.cleanup_steps")
    m.add_argument("--old", default=None, help="its value before, as preset names spell it (e.g. 50); leave it out to "
                                           "fold in only what '<preset>[SETTING=NEW]' runs added since the first relabel")
    m.add_argument("--new", required=True, help="its value now (e.g. 25)")
    m.add_argument("--methods", required=True, help="comma-separated methods the setting reaches (e.g. hybrid,hybrid_knn)")
    m.add_argument("--rerun-only", action="store_true",
                   help="a gated setting: it reaches only the cases (and methods) that '<preset>[SETTING=NEW]' ran")
    m.add_argument("--before", default=None, metavar="DATE",
                   help="when the preset's value changed (ISO, e.g. 2026-12-23T12:00): records dated from then on "
                        "are never moved under the old value")
    m.add_argument("--dry-run", action="store_true", help="print the counts, write nothing")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    results = out / "results" / "quality.jsonl"
    if args.command == "quality":
        from benchmarks.quality import plan_cases, run_quality
        from benchmarks.records import parse_changes
        from dhsp_lite.config import load_preset, with_changes
        from dhsp_lite.evaluation.methods import METHODS

        warnings.filterwarnings("ignore")
        shapes_all, conds_all = available_shapes(), list(CONDITIONS)
        try:
            grids = []
            for g in args.grid or [f"{args.shapes}/{args.conditions}"]:
                if "/" not in g:
                    raise argparse.ArgumentTypeError(f"grid {g!r} must read SHAPES/CONDITIONS")
                s, c = g.split("/", 1)
                grids.append((_names(s, shapes_all, "shape(s)"), _names(c, conds_all, "condition(s)")))
            methods = _names(args.methods, list(METHODS), "method(s)")
            preset = load_preset(args.preset)
            changes = {} if args.init in (None, preset.prior3d.init) else {"prior3d.init": args.init}
            changes.update(parse_changes(args.set))
            preset = with_changes(preset, changes)
        except (argparse.ArgumentTypeError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        if args.scheduler is not None:
            from dhsp_lite.executors import import_distributed

            try:
                if not args.scheduler.strip():
                    raise ValueError("--scheduler needs 'local' or an address such as tcp://HOST:8786")
                import_distributed()
            except (ImportError, ValueError) as exc:
                print(f"error: {exc}", file=sys.stderr)
                return 2
        n = run_quality(preset, plan_cases(grids), methods, jobs=args.jobs, results=results, seed=args.seed,
                        log=lambda m: print(m, flush=True), same_machine=args.same_machine,
                        texture=not args.no_texture, scheduler=args.scheduler,
                        mesh_dir=Path(args.keep_meshes).expanduser() if args.keep_meshes else None,
                        rerun=args.rerun)
        print(f"{n} new records in {results}")
        return 0
    if args.command == "relabel":
        from benchmarks.relabel import relabel_file

        path = Path(args.file) if args.file else results
        try:
            counts = relabel_file(path, args.preset, args.setting, args.old, args.new,
                                  {m.strip() for m in args.methods.split(",") if m.strip()}, dry_run=args.dry_run,
                                  rerun_only=args.rerun_only, before=args.before)
        except (OSError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"{path}: {counts['moved']} moved, {counts['dropped']} dropped (repeats), {counts['kept']} kept"
              + (" (dry run: nothing written)" if args.dry_run else ""))
        return 0
    from benchmarks.report import write_report

    path = write_report(results, out, preset=args.preset)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
