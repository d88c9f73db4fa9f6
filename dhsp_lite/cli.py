"""The ``dhsp-lite`` command: ``reconstruct``, ``demo`` and ``evaluate``.

Bad input or an unusable output folder ends with one line
``dhsp-lite: error: FILE: problem`` on stderr and exit code 2, before any
work starts and before anything is written. Ctrl-C stops cleanly (exit 130)
and keeps the finished stages' checkpoints for ``--resume``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import warnings
from pathlib import Path

from dhsp_lite import __version__
from dhsp_lite.config import (
    INIT_KINDS,
    PRESET_NAMES,
    auto_threads,
    free_cores,
    load_preset,
    with_changes,
    with_init,
)
from dhsp_lite.io import InputError, OutputWarning, check_output_dir

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


def by_preset(setting: str) -> str:
    """A setting's value in each preset, as the options' help states it: ``"ci and default: 1; paper: off"``.

    Args:
        setting: dotted path of the setting below a preset, e.g. ``"prior2d.max_move"``.

    Returns:
        The presets grouped by value, in :data:`PRESET_NAMES` order; None and False read ``off``,
        True ``on``.
    """
    groups: dict[str, list[str]] = {}
    for name in PRESET_NAMES:
        value: object = load_preset(name)
        for part in setting.split("."):
            value = getattr(value, part)
        groups.setdefault(_shown(value), []).append(name)
    return "; ".join(f"{' and '.join(names)}: {text}" for text, names in groups.items())


def _shown(value: object) -> str:
    """A setting's value as the options' help writes it: ``off``, ``on``, ``0.72``, ``10``, ``wrap``."""
    if value is None or value is False:
        return "off"
    if value is True:
        return "on"
    return f"{value:g}" if isinstance(value, float) else str(value)


def _add_run_options(p: argparse.ArgumentParser, default_preset: str | None) -> None:
    p.add_argument("--preset", choices=PRESET_NAMES, default=default_preset,
                   help="stage sizes (default: $DHSP_PRESET, else 'default')")
    p.add_argument("--init", choices=INIT_KINDS, default=None,
                   help="3D prior start mesh: wrap (an alpha wrap that keeps holes and cavities) or hull (the "
                        f"paper's convex hull) ({by_preset('prior3d.init')})")
    p.add_argument("--max-move", default=None, metavar="N|off",
                   help="2D step: ignore the seam copies of a vertex whose map reading jumps more than N mean "
                        f"edge lengths ({by_preset('prior2d.max_move')}; off: no limit)")
    p.add_argument("--denoise", default=None, metavar="G|off",
                   help="after the last iteration, average the points around each vertex when the cloud's noise "
                        f"gauge is at least G, i.e. on heavy noise only ({by_preset('prior2d.denoise_gauge')})")
    p.add_argument("--knn", default=None, metavar="K|off",
                   help="after the last iteration (where --denoise did not run), move each vertex to the mean of "
                        f"its K nearest points when the cloud has at least 4 points per vertex "
                        f"({by_preset('prior2d.final_knn')}; off: no such pass)")
    p.add_argument("--wide-knn", default=None, metavar="K|off",
                   help="after that pass, move each vertex to the mean of its K nearest points where the cloud "
                        f"reads 2 %%-level noise and has no thin walls ({by_preset('prior2d.wide_knn')})")
    p.add_argument("--quadric", default=None, choices=("on", "off"),
                   help="last of all, project each vertex onto a quadric fitted to its nearest points where a "
                        "cross-validation on the points says that predicts them better than the mesh (clean "
                        f"clouds with at least 2 points per vertex; {by_preset('prior2d.final_quadric')})")
    p.add_argument("--device", default="auto", help="auto (CUDA when present), cpu or cuda")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--no-prior2d", action="store_true", help="3D prior only (the Point2Mesh-like ablation)")
    p.add_argument("--no-texture", action="store_true", help="geometry only, no texture stage")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--threads", default="auto",
                   help="torch CPU threads: a number, or auto (default: the cores that are free now, the "
                        "usable cores minus the CPUs busy over 0.3 s, at least 1)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``dhsp-lite`` command."""
    parser = argparse.ArgumentParser(
        prog="dhsp-lite", description="Colored point cloud -> textured mesh (Deep Hybrid Self-Prior)."
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    rec = sub.add_parser("reconstruct", help="reconstruct a textured mesh from a colored point cloud")
    rec.add_argument("input", help="point cloud: .ply, .xyz, .txt (x y z [r g b]) or .npz")
    rec.add_argument("-o", "--out", required=True, help="output folder")
    _add_run_options(rec, None)
    rec.add_argument("--gt", help="ground-truth mesh: the report then holds the metrics")
    rec.add_argument("--resume", action="store_true", help="continue from the last finished stage")
    rec.add_argument("--drop-invalid", action="store_true", help="drop NaN/Inf points instead of failing")

    demo = sub.add_parser("demo", help="the whole pipeline on a built-in synthetic shape, with scores")
    demo.add_argument("--shape", default="blob", help="data_gen shape (default: blob)")
    demo.add_argument("--points", type=int, default=25000, help="number of input points (default 25000)")
    demo.add_argument("--noise", type=float, default=0.0, help="position noise, fraction of the size")
    demo.add_argument("-o", "--out", help="output folder (default: a new temporary folder)")
    _add_run_options(demo, "default")

    ev = sub.add_parser("evaluate", help="geometry metrics of a reconstruction against a ground truth")
    ev.add_argument("recon", help="reconstructed mesh")
    ev.add_argument("gt", help="ground-truth mesh")
    ev.add_argument("--json", action="store_true", help="print JSON")
    return parser


def _settings(args: argparse.Namespace):
    import torch

    from dhsp_lite.pipeline import RunSettings

    if args.threads == "auto":
        cores, busy = free_cores()
        threads = auto_threads((cores, busy))
        why = f"auto: {cores} cores, {busy:.1f} busy now"
    else:
        try:
            threads = int(args.threads)
        except ValueError:
            raise InputError(f"--threads must be a number or 'auto', got {args.threads!r}") from None
        if threads < 1:
            raise InputError(f"--threads must be >= 1, got {threads}")
        why = "--threads"
    torch.set_num_threads(threads)
    if not args.quiet:
        print(f"dhsp-lite: {threads} torch thread{'s' if threads > 1 else ''} ({why}; change with --threads N)")

    preset = load_preset(args.preset)
    if args.init is not None:
        preset = with_init(preset, args.init)
    if args.max_move is not None:
        try:  # Prior2DConfig checks the value and that the preset reads at the mesh's own vertices
            preset = with_changes(preset, {"prior2d.max_move": args.max_move})
        except ValueError as exc:
            raise InputError(f"--max-move with preset {preset.name!r}: {exc}") from None
    # the final passes' switches: one setting each, checked by Prior2DConfig
    for flag, value, key in (("--denoise", args.denoise, "prior2d.denoise_gauge"), ("--knn", args.knn, "prior2d.final_knn"),
                             ("--wide-knn", args.wide_knn, "prior2d.wide_knn"),
                             ("--quadric", None if args.quadric is None else str(args.quadric == "on"), "prior2d.final_quadric")):
        if value is not None:
            try:
                preset = with_changes(preset, {key: value})
            except ValueError as exc:
                raise InputError(f"{flag}: {exc}") from None
    return RunSettings(
        preset=preset,
        device=args.device,
        seed=args.seed,
        prior2d=not args.no_prior2d,
        texture=not args.no_texture,
        drop_invalid=getattr(args, "drop_invalid", False),
    )


def _print_report(report: dict, out_dir: Path) -> None:
    print(f"result: {out_dir / 'mesh.obj'} (+ mesh.mtl, mesh.png), {out_dir / 'mesh.glb'}")
    print(f"report: {out_dir / 'report.json'}")
    for rec in report["stages"]:
        print(f"  {rec['stage']:<10s} {rec['seconds']:8.1f} s")
    print(f"  {'total':<10s} {report['seconds_total']:8.1f} s")
    if "metrics" in report:
        m = report["metrics"]
        print(f"geometry vs ground truth: F@1% {m['f1']:.1f}  F@0.5% {m['f05']:.1f}  "
              f"CD {m['cd']:.4f}  NC {m['nc']:.3f}  EMD {m['emd']:.4f}")
    if "texture_metrics" in report:
        t = report["texture_metrics"]
        print(f"texture vs ground truth: PSNR {t['psnr']:.2f} dB  SSIM {t['ssim']:.3f}  IoU {t['iou']:.3f}"
              + (f"  colour error {t['color_error']:.4f}" if "color_error" in t else ""))
    if "texture_baseline" in report:
        b = report["texture_baseline"]
        print(f"  beside it, {b['method']}: PSNR {b['psnr']:.2f} dB  SSIM {b['ssim']:.3f}  "
              f"colour error {b['color_error']:.4f} (higher PSNR and SSIM, lower error are better)")


def _check_out(out: Path, resume: bool) -> None:
    """Check the output folder before any work; its warning (an earlier run's files) is shown once, here.

    Raises:
        InputError: the folder cannot be used (see :func:`dhsp_lite.io.check_output_dir`).
    """
    check_output_dir(out, resume)
    warnings.simplefilter("ignore", OutputWarning)  # the pipeline checks again: do not repeat the line


def _reconstruct(args: argparse.Namespace) -> int:
    from dhsp_lite.pipeline import reconstruct

    out = Path(args.out)
    _check_out(out, args.resume)
    report = reconstruct(args.input, out, _settings(args), gt_path=args.gt, resume=args.resume,
                         progress=not args.quiet)
    _print_report(report, out)
    return 0


def _demo(args: argparse.Namespace) -> int:
    from data_gen import write_example
    from dhsp_lite.pipeline import reconstruct

    if args.out:
        _check_out(Path(args.out), False)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="dhsp-demo-"))
    settings = _settings(args)
    print(f"demo: shape {args.shape!r}, {args.points} points, preset {settings.preset.name!r}, "
          f"seed {settings.seed}")
    t0 = time.perf_counter()
    input_path, gt_path = write_example(out / "example", shape=args.shape, n_points=args.points,
                                        noise=args.noise, seed=settings.seed)
    print(f"wrote the example input {input_path} and its ground truth {gt_path} "
          f"({time.perf_counter() - t0:.1f} s)")
    report = reconstruct(input_path, out, settings, gt_path=gt_path, progress=not args.quiet)
    _print_report(report, out)
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from dhsp_lite.evaluation.metrics import geometry_metrics
    from dhsp_lite.io import read_mesh

    recon, gt = read_mesh(args.recon), read_mesh(args.gt)
    try:
        scores = geometry_metrics(recon, gt)
    except ValueError as err:  # meshes that read but cannot be scored
        raise InputError(f"{args.recon} against {args.gt}: {err}") from err
    if args.json:
        print(json.dumps(scores, indent=1))
    else:
        for key, value in scores.items():
            print(f"{key:>12s} {value:.5g}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dhsp-lite`` console script."""
    args = build_parser().parse_args(argv)
    handlers = {"reconstruct": _reconstruct, "demo": _demo, "evaluate": _evaluate}
    warnings.simplefilter("default")
    warnings.formatwarning = lambda message, category, *rest: f"dhsp-lite: warning: {message}\n"
    threads = None
    if hasattr(args, "threads"):  # the run commands set torch's thread count: restore it afterwards
        import torch

        threads = torch.get_num_threads()
    try:
        return handlers[args.command](args)
    except InputError as err:
        print(f"dhsp-lite: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        out = getattr(args, "out", None)
        where = f" in {Path(out) / 'checkpoints'}" if out else ""
        print(f"\ndhsp-lite: interrupted; finished stages are kept{where}: rerun with --resume",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if threads is not None:
            import torch

            torch.set_num_threads(threads)


if __name__ == "__main__":
    sys.exit(main())

