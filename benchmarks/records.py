"""The one record schema of every benchmark's results file, and the file itself (JSON lines).

Every benchmark that keeps results (``docs/results/*.jsonl``) writes one flat JSON object per
result, with the same fields first:

- **the case**: ``shape`` (a data_gen shape, a shared mesh or a shared scan), ``condition`` (a key
  of :data:`dhsp_lite.evaluation.conditions.CONDITIONS`, or ``"scan"`` for a real scan as it came), ``preset``
  (with its changes, e.g. ``default[prior2d.max_move=off]``) and ``seed``;
- **what ran**: ``method`` (a name the file's benchmark defines: a method of
  :data:`dhsp_lite.evaluation.methods.METHODS`, a texture colouring, a hybrid variant, a final pass
  ``<base>+<pass>``);
- **the stamp**: ``date``, ``command`` (as :func:`shown_command` shows it: no machine's absolute
  path) and the machine (:data:`dhsp_lite.evaluation.methods.MACHINE_FIELDS`: CPU model and vector
  capability, torch threads, library versions, ...);
- then the benchmark's own measurements (``f1``, ``psnr``, ``seconds``, ...), and ``error`` for a
  method that failed.

:func:`append_record` refuses a record without these fields (``ValueError`` naming them), so a
benchmark cannot drift from the schema unnoticed. Records made before the schema was fixed
(2026-12-17) are kept as they were made and may lack stamp fields their benchmark did not record
yet (e.g. ``cpu_capability``); :func:`read_records` reads them all.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from dhsp_lite.evaluation.methods import MACHINE_FIELDS
from dhsp_lite.evaluation.methods import stamp as methods_stamp
from dhsp_lite.pipeline import json_default

#: The repository root (``benchmarks/`` is one of its folders).
ROOT = Path(__file__).resolve().parents[1]
#: Fields naming a record's case.
CASE_FIELDS: tuple[str, ...] = ("shape", "condition", "preset", "seed")
#: Fields saying when, by which command and on which machine a record was made.
STAMP_FIELDS: tuple[str, ...] = ("date", "command", *MACHINE_FIELDS)
#: Fields every new record carries.
REQUIRED_FIELDS: tuple[str, ...] = (*CASE_FIELDS, "method", *STAMP_FIELDS)


def shown_path(path: str | Path) -> str | None:
    """``path`` as the docs may show it: relative to the repository, or under ``~``; None elsewhere.

    The path as given (made absolute, not through its links) is tried first, then with its links
    resolved: a folder under ``~`` that links elsewhere (a cache on another disk) still shows as ``~/...``.
    """
    home = Path.home()
    for candidate in dict.fromkeys((Path(os.path.abspath(path)), Path(path).resolve())):
        if candidate.is_relative_to(ROOT):
            return candidate.relative_to(ROOT).as_posix() or "."
        if candidate.is_relative_to(home):
            return "~/" + candidate.relative_to(home).as_posix()
    return None


def shown_arg(arg: str) -> str:
    """A command-line argument as records show it: an absolute path in the repository or the home
    folder through :func:`shown_path` (no machine's absolute path), anything else as it is."""
    return (shown_path(arg) or arg) if arg.startswith("/") else arg


def parse_changes(items: Sequence[str], option: str = "--set") -> dict[str, str]:
    """``STAGE.FIELD=VALUE`` items of a command line (``--set``, ``--variant``) as a dict for
    :func:`dhsp_lite.config.with_changes`, keys and values stripped.

    Raises:
        ValueError: an item without ``=`` or without a key, named with ``option``.
    """
    changes: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"{option} {item!r}: expected STAGE.FIELD=VALUE")
        changes[key.strip()] = value.strip()
    return changes


def shown_command(prog: str, argv: Sequence[str] | None = None) -> str:
    """``prog`` and its arguments (``sys.argv[1:]`` when None) as records and docs show them (:func:`shown_arg`)."""
    return " ".join([prog, *(shown_arg(a) for a in (sys.argv[1:] if argv is None else argv))])


def current_command(command: str) -> str:
    """A recorded ``command`` as it is typed today: the harness was ``python -m dhsp_lite.bench``
    before it left the package, and the scripts were run as ``python benchmarks/bench_x.py``."""
    command = command.replace("python -m dhsp_lite.bench", "python -m benchmarks")
    return re.sub(r"^python benchmarks/(\w+)\.py\b", r"python -m benchmarks.\1", command)


def stamp(command: str) -> dict:
    """The stamp of a record made now by ``command`` on this machine (:data:`STAMP_FIELDS`)."""
    return methods_stamp(command)


def check_record(record: dict) -> None:
    """Raise ``ValueError`` naming the :data:`REQUIRED_FIELDS` that ``record`` lacks."""
    missing = [f for f in REQUIRED_FIELDS if f not in record]
    if missing:
        raise ValueError(f"a results record needs the fields {', '.join(missing)} (benchmarks.records); "
                         f"it has {', '.join(record) or 'none'}")


def append_record(path: Path, record: dict) -> None:
    """Check ``record`` (:func:`check_record`) and append it as one JSON line to ``path`` under an
    exclusive lock (safe across worker processes)."""
    check_record(record)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    line = json.dumps(record, default=json_default, allow_nan=True) + "\n"
    with open(path, "a", encoding="utf-8") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            fh.write(line)
            fh.flush()
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def read_records(path: Path) -> list[dict]:
    """All records of a JSON-lines results file (a torn last line is ignored)."""
    path = Path(path)
    if not path.exists():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out
