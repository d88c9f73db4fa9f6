"""Relabel the records of a preset whose setting changed: what ran under the old value says so.

When a preset's setting changes (``default``'s ``prior2d.cleanup_steps`` 50 -> 25, say), the
records made before the change no longer describe the preset of that name. They are kept, under
the name of what they are: the preset with the old value as a change,
``default[prior2d.cleanup_steps=50]`` (an ablation row of the report), and the variant records made
to test the new value, ``default[prior2d.cleanup_steps=25]``, become the preset's own. Only the
methods the setting reaches are moved (``start`` and the peers do not read a cleanup setting: their
records stay the preset's; the 3D-only ablation does, it runs the same cleanups without the 2D
step), and no number changes: each moved record gains ``relabelled_from``, its earlier preset name.

Per record of ``preset`` (its base name, :func:`dhsp_lite.config.split_preset_name`):

- a method the setting reaches, the setting absent from the name: the old value is added as the
  name's first change (``default[prior3d.channels=48]`` -> ``default[prior2d.cleanup_steps=50;
  prior3d.channels=48]``, which the report compares with ``default[prior2d.cleanup_steps=50]``);
- any method, the setting at the new value in the name: the setting is taken out of the name
  (``default[prior2d.cleanup_steps=25;prior2d.warm_cleanup=True]`` ->
  ``default[prior2d.warm_cleanup=True]``). For a method the setting does not reach, a record that
  then repeats one already there (same case, method and preset name, the same ``f1``) is dropped:
  the variant grid re-ran it unchanged;
- anything else stays as it is.

Without an old value (``old=None``) only the second rule applies: records the variant's runs add
after the switch are folded in, and the records moved the first time stay where they are (a
second full pass would move the preset's new records under the old value).

With ``rerun_only`` (``--rerun-only``), a setting that changes some cases only (a pass behind a gate,
such as ``prior2d.wide_knn``, which runs where the cloud reads 2 %-level noise) reaches a record only
where the variant ran its case (shape, condition, seed) and method: the preset's records of the
cases the variant did not run stay its own, as they are, and a repeat of a case where the gate stayed
shut is dropped only if it scored the same (the check that it did).

With ``before`` (``--before 2026-12-23T12:00``, the moment the preset's value changed), the first rule
reaches only records dated before it: a record made after the switch ran under the new value whatever
its name says (a variant of the new default, ``default[prior3d.res_blocks=4]``, must not gain the old
value). A record without a date counts as made before.

Usage::

    python -m benchmarks relabel --preset default --setting prior2d.cleanup_steps --old 50 --new 25 \\
        --methods hybrid,hybrid_knn [--before 2026-12-23T12:00] [--file docs/results/quality.jsonl] [--dry-run]
    python -m benchmarks relabel --preset default --setting prior2d.cleanup_steps --new 25 --methods hybrid,hybrid_knn
        # later: fold in what the variant's runs added since
"""

from __future__ import annotations

import json
import math
from collections import Counter
from datetime import datetime
from pathlib import Path

from dhsp_lite.config import split_preset_name
from dhsp_lite.io import atomic_path
from dhsp_lite.pipeline import json_default

__all__ = ["relabel_name", "relabel_records", "relabel_file"]


def _join(base: str, changes: dict[str, str]) -> str:
    return f"{base}[{';'.join(f'{k}={v}' for k, v in changes.items())}]" if changes else base


def relabel_name(name: str, preset: str, setting: str, old: str | None, new: str, reached: bool) -> str:
    """The name a record of preset ``name`` takes when ``preset``'s ``setting`` goes ``old`` -> ``new``.

    Args:
        name: the record's preset name (``default``, ``default[a=1;b=2]``).
        preset: the base preset whose setting changed.
        setting: ``stage.field`` of the setting.
        old, new: its value before and after, as preset names spell them (``50``, ``none``); ``old``
            None: fold in records of the new value only.
        reached: whether the record's method reads the setting.

    Returns:
        The new name (``name`` itself where nothing changes).
    """
    base, changes = split_preset_name(name)
    if base != preset:
        return name
    if changes.get(setting) == new:
        return _join(base, {k: v for k, v in changes.items() if k != setting})
    if old is not None and reached and setting not in changes:
        return _join(base, {setting: old, **changes})
    return name


def _same(a: dict, b: dict) -> bool:
    fa, fb = a.get("f1"), b.get("f1")
    if isinstance(fa, float) and isinstance(fb, float) and math.isnan(fa) and math.isnan(fb):
        return True
    return fa == fb


def relabel_records(
    records: list[dict], preset: str, setting: str, old: str | None, new: str, methods: set[str] | frozenset[str],
    rerun_only: bool = False, before: str | None = None,
) -> tuple[list[dict], Counter]:  # fmt: skip
    """Relabel ``records`` for ``preset``'s ``setting`` going ``old`` -> ``new`` (module docstring).

    Args:
        records: the file's records, in order.
        preset: the base preset name (``default``).
        setting: ``stage.field`` (``prior2d.cleanup_steps``).
        old, new: the values as preset names spell them (``old`` None: fold in the new value's
            records only).
        methods: the methods the setting reaches.
        rerun_only: the setting reaches a record only where the new value's records hold its case and
            method (a gated setting; module docstring).
        before: an ISO date (``2026-12-23`` or ``2026-12-23T12:00``, local time like the records' dates):
            the old value is added only to records whose ``date`` is earlier (undated records count as
            earlier).

    Returns:
        The records in their order (moved ones renamed, with ``relabelled_from``; repeats dropped)
        and counts: ``"moved"``, ``"dropped"`` and ``"kept"``.

    Raises:
        ValueError: ``old`` equals ``new``, or the setting is not ``stage.field``, or a record that
            would be dropped as a repeat scored differently from the one it repeats (the variant did
            change that method: it belongs in ``methods``), or ``before`` is not an ISO date.
    """
    cutoff = None
    if before is not None:
        try:
            cutoff = datetime.fromisoformat(before)
        except ValueError:
            raise ValueError(f"before must be an ISO date such as 2026-12-23T12:00, got {before!r}") from None
        if cutoff.tzinfo is not None:
            raise ValueError(f"before must be a local time without a zone, as the records' dates are, got {before!r}")
    if old == new:
        raise ValueError(f"old and new values of {setting} are the same ({old!r})")
    if "." not in setting or "=" in setting or ";" in setting:
        raise ValueError(f"setting must read stage.field (e.g. prior2d.cleanup_steps), got {setting!r}")
    key = lambda r, name: (r.get("shape"), r.get("condition"), r.get("seed", 0), r.get("method"), name)  # noqa: E731
    named = [(r, *split_preset_name(str(r.get("preset", "")))) for r in records]
    rerun = {key(r, None) for r, base, changes in named if base == preset and changes.get(setting) == new}
    renamed = []
    for r in records:
        name = str(r.get("preset", ""))
        reached = r.get("method") in methods and (not rerun_only or key(r, None) in rerun)
        made_before = cutoff is None or not r.get("date") or datetime.fromisoformat(str(r["date"])) < cutoff
        new_name = relabel_name(name, preset, setting, old if made_before else None, new, reached)
        renamed.append((r, name, new_name, reached))
    # what stays under its name, so that a renamed record can be seen to repeat it
    standing = {key(r, name): r for r, name, new_name, _ in renamed if new_name == name}
    out, counts = [], Counter()
    for r, name, new_name, reached in renamed:
        if new_name == name:
            out.append(r)
            counts["kept"] += 1
            continue
        twin = standing.get(key(r, new_name))
        if twin is not None and not reached:
            if not _same(twin, r):
                raise ValueError(
                    f"{r.get('shape')}/{r.get('condition')} seed {r.get('seed', 0)} {r.get('method')}: {name!r} scored "
                    f"F@1 {r.get('f1')} against {twin.get('f1')} under {new_name!r}; the setting reaches this method "
                    "(add it to the methods)")
            counts["dropped"] += 1
            continue
        out.append({**r, "preset": new_name, "relabelled_from": name})
        counts["moved"] += 1
    return out, counts


def relabel_file(path: Path, preset: str, setting: str, old: str | None, new: str, methods: set[str],
                 dry_run: bool = False, rerun_only: bool = False, before: str | None = None) -> Counter:
    """:func:`relabel_records` on a JSON-lines file, rewritten atomically (not at all with ``dry_run``).

    Raises:
        ValueError: as :func:`relabel_records`; a line that is not JSON (a torn last line: let the
            run that writes the file finish first).
    """
    path = Path(path)
    records = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}:{n} is not a JSON record ({exc.msg}); is a run still writing it?") from None
    out, counts = relabel_records(records, preset, setting, old, new, methods, rerun_only, before)
    if not dry_run:
        with atomic_path(path) as tmp:
            tmp.write_text("".join(json.dumps(r, default=json_default, allow_nan=True) + "\n" for r in out),
                           encoding="utf-8")
    return counts
