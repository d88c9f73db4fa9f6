"""Execute the teaching notebooks into reader copies with their outputs: ``docs/notebooks/``.

The notebooks in ``notebooks/`` are kept without outputs (CI runs them at ``ci``); this writes an
executed copy of each, run at the preset asked for, so a student can read the pictures and
tables before running anything. Each copy records the preset, the date, the CPU and the time each
notebook took in its metadata and in a first markdown cell. Pictures wider than ``--max-width``
pixels are downscaled (PNG outputs only; the interactive pythreejs views stay interactive in
JupyterLab and leave a static picture beside them, see ``dhsp_lite.viewing.viewer.static_picture``), and
a copy over ``--max-mb`` is reported. Files are written atomically.

    python notebooks/execute.py                         # every notebook at DHSP_PRESET (default: default)
    python notebooks/execute.py --preset ci 05 07       # two notebooks at ci
    python notebooks/execute.py --html                  # also an HTML file beside each copy
    python notebooks/execute.py --widgets               # keep the 3D views' state (interactive in HTML, MBs)

Copies at ``ci`` go to ``docs/notebooks/``, copies at another preset to ``docs/notebooks/<preset>/``
(so a ``default`` run never overwrites the ``ci`` copies); ``--out`` picks another folder.

At ``default`` the whole set takes hours on a 2-core CPU (notebook 02 ~10-20 minutes, 04 ~25,
07's sweeps, each row a whole default run on four shapes, the rest): start it before a long
break. Execution stops at the first failing cell of a notebook (or a dead kernel) and that
notebook's copy is not written (the error is printed); the others go on.
"""

from __future__ import annotations

import argparse
import base64
import datetime as _dt
import io
import os
import sys
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError, DeadKernelError

from dhsp_lite.io import write_bytes_atomic

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def _downscale_png(data: str, max_width: int) -> str:
    """A base64 PNG no wider than ``max_width`` (unchanged when it already is)."""
    from PIL import Image

    image = Image.open(io.BytesIO(base64.b64decode(data)))
    if image.width <= max_width:
        return data
    height = max(1, round(image.height * max_width / image.width))
    out = io.BytesIO()
    image.resize((max_width, height), Image.LANCZOS).save(out, format="PNG", optimize=True)
    return base64.b64encode(out.getvalue()).decode("ascii")


def shrink_images(nb: nbformat.NotebookNode, max_width: int) -> int:
    """Downscale every PNG output of ``nb`` wider than ``max_width`` in place; return how many."""
    count = 0
    for cell in nb.cells:
        for output in cell.get("outputs", []):
            data = output.get("data", {})
            if "image/png" in data:
                small = _downscale_png(data["image/png"], max_width)
                if small is not data["image/png"]:
                    data["image/png"] = small
                    count += 1
    return count


def execute(path: Path, out_dir: Path, preset: str, timeout: int, max_width: int, html: bool,
            widgets: bool = False) -> tuple[float, Path]:
    """Execute one notebook at ``preset`` and write its reader copy; return (seconds, copy path).

    ``widgets``: keep the interactive views' state (megabytes of mesh buffers) so that the HTML
    copy can draw them; without it the views' static pictures are what a reader sees.
    """
    nb = nbformat.read(path, as_version=4)
    os.environ["DHSP_PRESET"] = preset  # the kernel inherits it
    client = NotebookClient(nb, timeout=timeout, kernel_name="python3", store_widget_state=widgets,
                            resources={"metadata": {"path": str(HERE)}})
    t0 = time.perf_counter()
    client.execute()
    seconds = time.perf_counter() - t0
    shrink_images(nb, max_width)
    from dhsp_lite.evaluation.methods import cpu_model

    cpu = cpu_model()
    stamp = {"preset": preset, "date": _dt.datetime.now().isoformat(timespec="seconds"), "cpu": cpu,
             "cores": os.cpu_count(), "threads": os.environ.get("OMP_NUM_THREADS", "torch's default"),
             "seconds": round(seconds, 1), "load_average": round(os.getloadavg()[0], 2)}
    nb.metadata["dhsp_executed"] = stamp
    note = nbformat.v4.new_markdown_cell(
        f"*Executed copy: preset `{preset}`, {stamp['date'][:10]}, {cpu} ({stamp['cores']} cores, torch threads: "
        f"{stamp['threads']}), {seconds:.0f} s, load average {stamp['load_average']} at the end. The clean notebook is "
        f"`notebooks/{path.name}`; `python notebooks/execute.py` rebuilds this copy.*"
    )
    note["id"] = "executed-copy-note"
    nb.cells.insert(0, note)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / path.name
    write_bytes_atomic(target, nbformat.writes(nb).encode("utf-8"))
    if html:
        from nbconvert import HTMLExporter

        body, _ = HTMLExporter().from_notebook_node(nb)
        write_bytes_atomic(target.with_suffix(".html"), body.encode("utf-8"))
    return seconds, target


def default_out_dir(preset: str) -> Path:
    """Where the copies at ``preset`` go: ``docs/notebooks/`` at ``ci``, ``docs/notebooks/<preset>/`` otherwise."""
    base = ROOT / "docs" / "notebooks"
    return base if preset == "ci" else base / preset


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("which", nargs="*", help="notebook numbers or names (default: all)")
    parser.add_argument("--preset", default=os.environ.get("DHSP_PRESET", "default"), choices=("ci", "default", "paper"))
    parser.add_argument("--out", default=None,
                        help="folder of the copies (default: docs/notebooks/ at ci, docs/notebooks/<preset>/ otherwise)")
    parser.add_argument("--timeout", type=int, default=7200, help="seconds per cell")
    parser.add_argument("--max-width", type=int, default=900, help="pixels; wider PNG outputs are downscaled")
    parser.add_argument("--max-mb", type=float, default=5.0, help="warn when a copy is larger")
    parser.add_argument("--html", action="store_true", help="also write an HTML file beside each copy")
    parser.add_argument("--widgets", action="store_true", help="keep the interactive views' state (large files)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads of the kernels (OMP_NUM_THREADS; default: torch's, every core). "
                             "1 on a machine that is busy with other work: two spinning threads on a shared "
                             "2-core machine made notebook 02 take 692 s at ci instead of ~40 s")
    args = parser.parse_args(argv)
    notebooks = sorted(HERE.glob("[0-9][0-9]_*.ipynb"))
    if args.which:
        notebooks = [p for p in notebooks if any(p.name.startswith(w) or p.stem == w for w in args.which)]
        if not notebooks:
            parser.error(f"no notebook matches {args.which}")
    if args.threads is not None:
        if args.threads < 1:
            parser.error("--threads must be >= 1")
        os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(args.threads)  # the kernels inherit it
    out_dir = Path(args.out) if args.out else default_out_dir(args.preset)
    failed = 0
    for path in notebooks:
        print(f"{path.name} at {args.preset} ...", flush=True)
        try:
            seconds, target = execute(path, out_dir, args.preset, args.timeout, args.max_width, args.html,
                                      args.widgets)
        except (CellExecutionError, DeadKernelError) as exc:  # a dead kernel must not stop the others
            failed += 1
            print(f"  failed, no copy written:\n{str(exc)[-1500:]}", file=sys.stderr)
            continue
        mb = target.stat().st_size / 2**20
        print(f"  {seconds:.0f} s -> {target.relative_to(ROOT) if target.is_relative_to(ROOT) else target} "
              f"({mb:.1f} MB{'; over --max-mb' if mb > args.max_mb else ''})", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
