"""Small tables without pandas: markdown rendering and a list-of-rows table with a plot."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

from dhsp_lite.io import write_bytes_atomic

#: Everything after this line in a generated markdown file is hand-written and kept on regeneration.
NOTES_MARKER = "<!-- notes below are written by hand and kept when this file is regenerated -->"


def write_keeping_notes(path: str | os.PathLike, text: str) -> Path:
    """Write a generated markdown file atomically, keeping the hand-written notes of the old one.

    The part of the existing file from :data:`NOTES_MARKER` on is appended to ``text``.

    Args:
        path: the markdown file.
        text: the generated part.

    Returns:
        The path written.
    """
    path = Path(path)
    notes = ""
    if path.exists():
        old = path.read_text(encoding="utf-8")
        at = old.find(NOTES_MARKER)
        if at >= 0:
            notes = "\n" + old[at:]
    write_bytes_atomic(path, (text.rstrip("\n") + "\n" + notes).encode("utf-8"))
    return path


def write_section(path: str | os.PathLike, name: str, body: str, title: str = "") -> Path:
    """Replace the ``<!-- name -->`` … ``<!-- /name -->`` section of a markdown file, atomically.

    For a file several runs of one benchmark fill part by part; the other sections, and anything
    outside the markers, are kept. A missing section is appended (a missing file starts with
    ``title``).

    Args:
        path: the markdown file.
        name: the section's marker name.
        body: the section's new text.
        title: the first line of a new file.

    Returns:
        The path written.
    """
    path = Path(path)
    start, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    old = path.read_text(encoding="utf-8") if path.exists() else f"{title}\n"
    block = f"{start}\n{body.rstrip()}\n{end}\n"
    if start in old and end in old:
        head, rest = old.split(start, 1)
        new = head + block + rest.split(end, 1)[1].lstrip("\n")
    else:
        new = old.rstrip() + "\n\n" + block
    write_bytes_atomic(path, new.encode("utf-8"))
    return path


def fmt(value, digits: int = 3) -> str:
    """A table cell: '–' for missing / NaN, 'inf' kept, floats with ``digits`` significant places."""
    if value is None:
        return "–"
    if isinstance(value, float):
        if math.isnan(value):
            return "–"
        if math.isinf(value):
            return "inf"
        if value == 0.0:
            return "0"
        mag = abs(value)
        if mag >= 1000:
            return f"{value:.0f}"
        if mag >= 1:
            return f"{value:.2f}"
        return f"{value:.{digits}g}"
    return str(value)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence], align_right_from: int = 1) -> str:
    """Render a GitHub markdown table.

    Args:
        header: column titles.
        rows: one sequence of cells per row (formatted with :func:`fmt`).
        align_right_from: index of the first right-aligned (numeric) column.

    Returns:
        The table text, one line per row, ending with a newline.
    """
    head = "| " + " | ".join(str(h) for h in header) + " |"
    sep = "|" + "|".join("---" if i < align_right_from else "---:" for i in range(len(header))) + "|"
    body = ["| " + " | ".join(fmt(c) for c in row) + " |" for row in rows]
    return "\n".join([head, sep, *body]) + "\n"


def nanmean(values: Sequence[float]) -> float:
    """Mean of the finite-or-inf values that are not NaN; NaN when there are none."""
    vals = [float(v) for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return sum(vals) / len(vals) if vals else float("nan")


class Table:
    """A list of row dicts with a markdown view and a plot (a stand-in for a small DataFrame).

    Attributes:
        rows: one dict per row.
        index: the key naming a row's group (e.g. ``"config"``).
        columns: metric keys shown by :meth:`to_markdown` and :meth:`mean`.
    """

    def __init__(self, rows: list[dict], index: str = "config", columns: Sequence[str] = ()):
        self.rows = list(rows)
        self.index = index
        self.columns = list(columns) or sorted({k for r in rows for k, v in r.items() if isinstance(v, float)})

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict:
        return self.rows[i]

    def groups(self) -> list[str]:
        """The distinct values of the index key, in first-seen order."""
        return list(dict.fromkeys(r[self.index] for r in self.rows))

    def mean(self) -> dict[str, dict[str, float]]:
        """``{group: {column: mean over the group's rows}}`` (NaNs ignored)."""
        return {
            g: {c: nanmean([r.get(c) for r in self.rows if r[self.index] == g]) for c in self.columns}
            for g in self.groups()
        }

    def column(self, name: str, group: str | None = None) -> list:
        """The values of one column (of one group's rows when ``group`` is given)."""
        return [r.get(name) for r in self.rows if group is None or r[self.index] == group]

    def to_markdown(self, per_row: bool = False) -> str:
        """The group means (one line per group) or, with ``per_row``, every row."""
        if per_row:
            keys = [k for k in self.rows[0] if k not in self.columns] if self.rows else []
            keys = [k for k in keys if isinstance(self.rows[0][k], (str, int, float))]
            return markdown_table(keys + self.columns, [[r.get(k) for k in keys + self.columns] for r in self.rows],
                                  align_right_from=len(keys))
        means = self.mean()
        n = {g: sum(1 for r in self.rows if r[self.index] == g) for g in means}
        return markdown_table([self.index, "rows", *self.columns],
                              [[g, n[g], *[m[c] for c in self.columns]] for g, m in means.items()])

    def _repr_markdown_(self) -> str:
        return self.to_markdown()

    def __repr__(self) -> str:
        return self.to_markdown()

    def plot(self, metric: str, ax=None, by: str | None = "shape"):
        """Bar chart of ``metric`` per group (one bar per ``by`` value side by side).

        Args:
            metric: a column.
            ax: matplotlib axes (None: a new figure).
            by: second key splitting the bars (e.g. ``"shape"``); None plots the group means.

        Returns:
            The axes.
        """
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(self.groups())), 3.2))
        groups = self.groups()
        subs = list(dict.fromkeys(r[by] for r in self.rows)) if by else [None]
        width = 0.8 / len(subs)
        for j, sub in enumerate(subs):
            ys = [nanmean([r.get(metric) for r in self.rows if r[self.index] == g and (sub is None or r[by] == sub)])
                  for g in groups]
            ax.bar([i + (j - (len(subs) - 1) / 2) * width for i in range(len(groups))], ys, width,
                   label=str(sub) if sub is not None else None)
        ax.set_xticks(range(len(groups)))
        ax.set_xticklabels(groups, rotation=20, ha="right")
        ax.set_ylabel(metric)
        if by and len(subs) > 1:
            ax.legend(fontsize=8)
        return ax
