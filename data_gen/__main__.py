"""Command line: write a synthetic input cloud and its ground truth.

Examples::

    python -m data_gen --list
    python -m data_gen --shape torus --points 25000 --noise 0.01 --seed 0 -o runs/torus
    python -m data_gen --mesh /path/to/textured.obj --points 10000 --noise 0 -o runs/spot
"""

from __future__ import annotations

import argparse
import sys

from data_gen.sample import write_example
from data_gen.shapes import SHAPE_DESCRIPTIONS, SHAPES
from dhsp_lite.io import InputError, check_writable_dir

PROG = "python -m data_gen"


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from err
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from err
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m data_gen``."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Sample a colored point cloud (input.ply) from a textured mesh and write the mesh (gt.obj).",
    )
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--shape", choices=SHAPES, help="procedural ground-truth shape")
    source.add_argument(
        "--mesh", metavar="FILE", help="a mesh file (OBJ with texture, GLB, PLY, ...), own coordinates"
    )
    parser.add_argument("--list", action="store_true", help="list the procedural shapes and exit")
    parser.add_argument(
        "--points", type=_positive_int, default=25000, help="number of points (default 25000)"
    )
    parser.add_argument(
        "--noise",
        type=_non_negative,
        default=0.0,
        help="position noise sigma, fraction of the longest side (0.01 = 1%%)",
    )
    parser.add_argument(
        "--color-noise", type=_non_negative, default=0.0, help="color noise sigma (colors in [0, 1])"
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("-o", "--out", metavar="DIR", help="output folder")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status.

    Bad arguments exit with 2 and argparse's usage; a bad ``--mesh`` file or
    an unusable ``-o`` folder returns 2 after one line
    ``python -m data_gen: error: FILE: problem``, before anything is written.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.list:
        for name in SHAPES:
            print(f"{name:8s} {SHAPE_DESCRIPTIONS[name]}")
        return 0
    if args.shape is None and args.mesh is None:
        parser.error("give --shape NAME or --mesh FILE (or --list)")
    if args.out is None:
        parser.error("give the output folder with -o DIR")
    try:
        check_writable_dir(args.out)
        input_path, gt_path = write_example(
            args.out,
            shape=args.shape,
            mesh_path=args.mesh,
            n_points=args.points,
            noise=args.noise,
            color_noise=args.color_noise,
            seed=args.seed,
        )
    except InputError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    except ValueError as err:
        parser.error(str(err))
    others = sorted(p.name for p in gt_path.parent.glob("gt.*") if p.name != gt_path.name)
    print(
        f"wrote {input_path} ({args.points} points, noise {args.noise:g}, color noise {args.color_noise:g})"
    )
    print(f"wrote {gt_path}" + (f" (+ {', '.join(others)})" if others else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
