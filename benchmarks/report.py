"""``docs/RESULTS.md`` and the plots, from the JSON lines of the quality benchmark.

Means are taken over the shapes that have every method of the table (so that a mean never
mixes shape sets); the number of shapes is given with each table. The tables hold one seed (the
most common one); cases run with more seeds get a table of their spread.
"""

from __future__ import annotations

import datetime
import math
import statistics
from collections import Counter
from pathlib import Path

from benchmarks.records import current_command, read_records, shown_path
from dhsp_lite.config import split_preset_name
from dhsp_lite.evaluation.conditions import CONDITIONS, NOISE_CONDITIONS, SPARSITY_CONDITIONS, get_condition
from dhsp_lite.evaluation.methods import GEOMETRY_METHODS as RUN_GEOMETRY_METHODS
from dhsp_lite.evaluation.methods import METHOD_LABELS, TEXTURE_METHODS
from dhsp_lite.evaluation.tables import fmt, markdown_table, nanmean, write_keeping_notes

GEOMETRY_COLUMNS = (("f1", "F@1 % ↑"), ("f05", "F@0.5 % ↑"), ("cd", "CD ↓"), ("nc", "NC ↑"), ("emd", "EMD ↓"))
TEXTURE_COLUMNS = (("psnr", "PSNR ↑"), ("ssim", "SSIM ↑"), ("iou", "IoU ↑"), ("niqe", "NIQE ↓"))
TEXTURE_LABELS = {"hybrid": "hybrid: DIP texture", "hybrid_vc": "vertex-colour network", "poisson": "Poisson vertex colours"}
SMOOTHERS = ("p2m_s", "3d_taubin", "3d_knn")
#: The earlier default's hybrid, read from the records of preset ``<preset>-v1`` (see :func:`write_report`).
OLD_DEFAULT = "hybrid_v1"
OLD_DEFAULT_LABEL = "old default: hull start, no seam limit"
#: Geometry methods of the tables: the benchmark's, then the old default.
GEOMETRY_METHODS = (*RUN_GEOMETRY_METHODS, OLD_DEFAULT)
#: What the default preset is meant to reach, per condition: ``(kind, value)`` with kind ``"min"``
#: (mean F@1 % at least ``value``) or ``"poisson"`` (mean F@1 % ahead of tuned Poisson by ``value``).
TARGETS: dict[str, tuple[str, float]] = {
    "clean": ("min", 98.5),
    "noise1": ("min", 96.0),
    "noise2": ("min", 84.0),
    "noise5": ("poisson", 10.0),
    "pts1k": ("min", 90.0),
    "pts300": ("poisson", 0.0),
}
#: The conditions of the robust default's acceptance grid (the paper's claim is counted on them; other
#: conditions, such as 5k points, are shown beside it).
GRID_CONDITIONS = ("clean", "noise1", "noise2", "noise5", "noise10", "pts1k", "pts300")
#: A case "collapses" when the hybrid ends this many F@1 points below its own start or 3D-only ablation.
COLLAPSE_POINTS = 2.0
#: Seed standard deviation allowed per case (F@1 points).
SEED_SD_LIMIT = 2.0


class Results:
    """Index of the records: ``(shape, condition, method) -> record`` (last one wins)."""

    def __init__(self, records: list[dict]):
        self.records = [r for r in records if "error" not in r and "skipped" not in r]
        self.by_key = {(r["shape"], r["condition"], r["method"]): r for r in self.records}
        # a failure that a later (resumed) run fixed is not reported
        self.errors = [r for r in records if "error" in r and (r["shape"], r["condition"], r["method"]) not in self.by_key]

    def shapes(self, condition: str | None = None) -> list[str]:
        return list(dict.fromkeys(r["shape"] for r in self.records if condition in (None, r["condition"])))

    def methods(self, conditions, candidates) -> list[str]:
        present = {m for (_, c, m) in self.by_key if c in conditions}
        return [m for m in candidates if m in present]

    def common_shapes(self, conditions, methods) -> list[str]:
        """Shapes with every (condition, method) of the table."""
        return [s for s in self.shapes() if all((s, c, m) in self.by_key for c in conditions for m in methods)]

    def get(self, shape: str, condition: str, method: str, key: str) -> float:
        rec = self.by_key.get((shape, condition, method))
        value = None if rec is None else rec.get(key)
        return float("nan") if value is None else float(value)

    def mean(self, shapes, condition: str, method: str, key: str) -> float:
        return nanmean([self.get(s, condition, method, key) for s in shapes])


#: A sweep condition joins the robustness / sparsity tables once it is measured on this many shapes
#: (or on every shape measured clean, if fewer).
MIN_SWEEP_SHAPES = 3


def _cpu_models(records) -> Counter:
    """How many results each CPU model produced (older records, without the field: 'not recorded'), with
    torch's kernel capability where the record has it (one model name can hide two machines)."""
    return Counter(r.get("cpu_model", "not recorded") + (f" ({r['cpu_capability']})" if r.get("cpu_capability") else "")
                   for r in records)


def _scoring(rec: dict) -> str:
    sc = rec.get("scoring") or {"n_samples": 100_000, "emd_samples": 2000, "render_size": 256, "n_views": 16,
                                "niqe_size": 384}
    return (f"{sc['n_samples']:,} samples per surface, EMD on {sc['emd_samples']:,}, {sc['n_views']} views at "
            f"{sc['render_size']}², NIQE at {sc['niqe_size'] or sc['render_size']}²")


def _label(method: str) -> str:
    return OLD_DEFAULT_LABEL if method == OLD_DEFAULT else METHOD_LABELS.get(method, method)


def _main_table(res: Results, condition: str) -> tuple[str, list[str], list[str]]:
    """The condition's mean table over the shapes that have every method of the table.

    A method measured on fewer than half of the shapes the hybrid has (e.g. one added to the
    benchmark lately) is named under the table instead of shrinking it to the shapes it has.
    """
    methods = res.methods([condition], GEOMETRY_METHODS)
    anchor = [s for s in res.shapes(condition) if (s, condition, "hybrid") in res.by_key] or res.shapes(condition)
    coverage = {m: sum((s, condition, m) in res.by_key for s in anchor) for m in methods}
    partial = [m for m in methods if 2 * coverage[m] < len(anchor)]
    full = [m for m in methods if m not in partial]
    shapes = res.common_shapes([condition], full)
    if not shapes:  # nothing complete yet: the methods that every shape has
        shapes = res.shapes(condition)
        full = [m for m in full if all((s, condition, m) in res.by_key for s in shapes)]
    rows = [[_label(m), *[res.mean(shapes, condition, m, k) for k, _ in GEOMETRY_COLUMNS],
             res.mean(shapes, condition, m, "seconds")] for m in full]
    text = markdown_table(["method", *[t for _, t in GEOMETRY_COLUMNS], "wall s"], rows)
    if partial:
        text += "\nNot on every one of these shapes yet (left out of the means): " + ", ".join(
            f"{_label(m)} ({coverage[m]} of {len(anchor)} shapes)" for m in partial) + "."
    return text, shapes, full


def _describe(condition: str) -> str:
    c = get_condition(condition)
    text = f"{c.n_points:,} points, position noise σ {100 * c.noise:g} % of the longest side"
    return text + (f", colour noise σ {c.color_noise:g}" if c.color_noise else "")


def _per_shape(res: Results, shapes, condition: str, methods, key: str) -> str:
    rows = [[s, *[res.get(s, condition, m, key) for m in methods]] for s in shapes]
    rows.append(["**mean**", *[res.mean(shapes, condition, m, key) for m in methods]])
    return markdown_table(["shape", *methods], rows)


def _poisson_settings(res: Results, conditions) -> str:
    rows = []
    for c in conditions:
        wins = Counter(res.by_key[(s, c, "poisson")].get("setting") for s in res.shapes(c) if (s, c, "poisson") in res.by_key)
        if not wins:
            continue
        per_shape = "; ".join(f"{s}: {res.by_key[(s, c, 'poisson')].get('setting')}"
                              for s in res.shapes(c) if (s, c, "poisson") in res.by_key)
        # the best single setting for the whole condition (mean F@1 over its shapes)
        keys = [m for m in dict.fromkeys(m for (_, cc, m) in res.by_key if cc == c and m.startswith("poisson_k"))]
        shapes = [s for s in res.shapes(c) if all((s, c, k) in res.by_key for k in keys)]
        best = max(keys, key=lambda k: res.mean(shapes, c, k, "f1")) if keys and shapes else None
        best_txt = f"{best.removeprefix('poisson_')} ({fmt(res.mean(shapes, c, best, 'f1'))})" if best else "–"
        rows.append([c, per_shape, best_txt])
    return markdown_table(["condition", "winning setting per shape", "best fixed setting (mean F@1 %)"], rows, 3)


def _texture_table(res: Results, condition: str) -> str | None:
    methods = res.methods([condition], TEXTURE_METHODS)
    shapes = res.common_shapes([condition], methods)
    shapes = [s for s in shapes if math.isfinite(res.get(s, condition, methods[0], "iou"))] if methods else []
    if not shapes:
        return None
    rows = [[TEXTURE_LABELS[m], *[res.mean(shapes, condition, m, k) for k, _ in TEXTURE_COLUMNS]] for m in methods]
    rows.append(["ground truth (NIQE of its renders)", None, None, None, res.mean(shapes, condition, methods[0], "niqe_gt")])
    text = markdown_table(["texture", *[t for _, t in TEXTURE_COLUMNS]], rows)
    text += f"\nShapes ({len(shapes)}): {', '.join(shapes)}. Per shape, PSNR (dB):\n\n"
    return text + _per_shape(res, shapes, condition, methods, "psnr")


def _texture_noise_table(res: Results, noisy: str = "color10", clean: str = "clean") -> str | None:
    """Texture scores with and without colour noise, on the shapes that have both."""
    methods = [m for m in res.methods([clean, noisy], TEXTURE_METHODS)
               if all(any((s, c, m) in res.by_key for s in res.shapes()) for c in (clean, noisy))]
    shapes = [s for s in res.common_shapes([clean, noisy], methods)
              if all(math.isfinite(res.get(s, c, m, "psnr")) for c in (clean, noisy) for m in methods)]
    if not shapes:
        return None
    rows = []
    for m in methods:
        row = [TEXTURE_LABELS[m]]
        for key in ("psnr", "ssim"):
            a, b = res.mean(shapes, clean, m, key), res.mean(shapes, noisy, m, key)
            row += [a, b, b - a]
        rows.append(row)
    text = markdown_table(["texture", f"PSNR {clean}", f"PSNR {noisy}", "Δ PSNR", f"SSIM {clean}", f"SSIM {noisy}",
                           "Δ SSIM"], rows)
    return f"Colour noise, same shapes ({len(shapes)}: {', '.join(shapes)}), {clean} vs {noisy}:\n\n" + text


def _sweep_table(res: Results, conditions, key: str) -> tuple[str, list[str], list[str], list[str]]:
    conds = [c for c in conditions if any(cc == c for (_, cc, _) in res.by_key)]
    methods = res.methods(conds, GEOMETRY_METHODS)
    methods = [m for m in methods if all(any((s, c, m) in res.by_key for s in res.shapes()) for c in conds)]
    shapes = res.common_shapes(conds, methods)
    rows = [[_label(m), *[res.mean(shapes, c, m, key) for c in conds]] for m in methods]
    return markdown_table(["method", *conds], rows), conds, methods, shapes


def _plot_lines(res: Results, conds, methods, shapes, xkey: str, keys, path: Path, xlabel: str, log_x: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xs = [CONDITIONS[c].n_points if xkey == "n_points" else 100 * CONDITIONS[c].noise for c in conds]
    order = sorted(range(len(xs)), key=lambda i: xs[i])
    fig, axes = plt.subplots(1, len(keys), figsize=(5.2 * len(keys), 3.8))
    axes = [axes] if len(keys) == 1 else list(axes)
    for ax, (key, title) in zip(axes, keys, strict=True):
        for m in methods:
            ys = [res.mean(shapes, conds[i], m, key) for i in order]
            style = "-o" if m in ("hybrid", "3d_only", "poisson") else "--."
            ax.plot([xs[i] for i in order], ys, style, label=_label(m), lw=2 if m == "hybrid" else 1)
        if log_x:
            ax.set_xscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"mean over {len(shapes)} shapes: {', '.join(shapes)}", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _findings(res: Results, conditions) -> list[str]:
    """Plain statements of where the hybrid beats the 3D-only ablation, the smoothers and Poisson."""
    lines = []
    for c in conditions:
        shapes = [s for s in res.shapes(c) if (s, c, "hybrid") in res.by_key]
        if not shapes:
            continue
        parts = []
        for peer in ("3d_only", *SMOOTHERS, "poisson"):
            both = [s for s in shapes if (s, c, peer) in res.by_key]
            if not both:
                continue
            d = [res.get(s, c, "hybrid", "f1") - res.get(s, c, peer, "f1") for s in both]
            wins = sum(1 for x in d if x > 0)
            parts.append(f"{_label(peer)}: better on {wins}/{len(both)} shapes, mean ΔF@1 {nanmean(d):+.1f}")
        lines.append(f"- **{c}** (hybrid vs …) " + "; ".join(parts) + ".")
    return lines


def _seed_table(records: list[dict]) -> str | None:
    """F@1 % per seed for every (shape, condition, method) measured with more than one seed on one CPU model."""
    by: dict[tuple[str, str, str, str], dict[int, float]] = {}
    for r in records:
        if "error" in r or "skipped" in r or r.get("f1") is None:
            continue
        key = (r["shape"], r["condition"], r["method"], r.get("cpu_model", "not recorded"))
        by.setdefault(key, {})[int(r.get("seed", 0))] = float(r["f1"])
    rows = []
    for (shape, cond, method, cpu), per_seed in by.items():
        if len(per_seed) < 2 or method.startswith("poisson_k"):
            continue
        values = [per_seed[k] for k in sorted(per_seed)]
        rows.append([shape, cond, _label(method), cpu, ", ".join(str(k) for k in sorted(per_seed)),
                     " / ".join(fmt(v) for v in values), statistics.mean(values), statistics.stdev(values),
                     min(values), max(values)])
    if not rows:
        return None
    order = {m: i for i, m in enumerate(METHOD_LABELS.values())}
    rows.sort(key=lambda r: (r[0], r[1], order.get(r[2], 99), r[3]))
    return markdown_table(["shape", "condition", "method", "CPU model", "seeds", "F@1 % per seed", "mean", "sd",
                           "min", "max"], rows, 6)


def _init_table(base: Results, wrap: Results) -> str | None:
    """Hull start vs alpha-wrap start (records of ``<preset>+wrap``), on the cases both have."""
    rows = []
    for shape, cond, method in wrap.by_key:
        if method not in ("3d_only", "hybrid") or (shape, cond, method) not in base.by_key:
            continue
        row = [shape, cond, _label(method), base.get(shape, cond, "hull", "f1")]
        for key in ("f1", "f05", "cd", "nc"):
            row += [base.get(shape, cond, method, key), wrap.get(shape, cond, method, key)]
        rows.append(row)
    if not rows:
        return None
    rows.sort(key=lambda r: (r[0], r[1], r[2]))
    header = ["shape", "condition", "method", "hull F@1"]
    for name in ("F@1 % ↑", "F@0.5 % ↑", "CD ↓", "NC ↑"):
        header += [f"{name} hull start", "wrap start"]
    return markdown_table(header, rows, align_right_from=3)


def _seed_sds(records: list[dict], method: str = "hybrid") -> dict[tuple[str, str], tuple[float, float, int]]:
    """(shape, condition) -> (mean, sample sd, number of seeds) of ``method``'s F@1 over its seeds, one CPU model."""
    by: dict[tuple[str, str, str], dict[int, float]] = {}
    for r in records:
        if r.get("method") != method or "error" in r or r.get("f1") is None:
            continue
        by.setdefault((r["shape"], r["condition"], r.get("cpu_model", "not recorded")), {})[int(r.get("seed", 0))] = float(r["f1"])
    out = {}
    for (shape, cond, _), per_seed in by.items():
        if len(per_seed) >= 2 and ((shape, cond) not in out or len(per_seed) > out[(shape, cond)][2]):
            values = list(per_seed.values())
            out[(shape, cond)] = (statistics.mean(values), statistics.stdev(values), len(values))
    return out


def _target_text(kind: str, value: float) -> str:
    return f"≥ {value:g}" if kind == "min" else f"tuned Poisson + {value:g}"


def _targets_section(res: Results, every_seed: list[dict]) -> list[str]:
    """Mean F@1 % per condition against :data:`TARGETS`, with the peers and the seed spread."""
    columns = [m for m in ("hybrid", "3d_only", "3d_knn", "hybrid_knn", OLD_DEFAULT, "poisson", "apss")
               if any(k[2] == m for k in res.by_key)]
    sds = _seed_sds(every_seed)
    rows = []
    for cond, (kind, value) in TARGETS.items():
        shapes = res.common_shapes([cond], [m for m in ("hybrid", "poisson") if m in columns])
        if not shapes:
            continue
        means = {m: res.mean(shapes, cond, m, "f1") for m in columns}
        bar = value if kind == "min" else means.get("poisson", float("nan")) + value
        hyb = means.get("hybrid", float("nan"))
        spread = [sds[(s, cond)][1] for s in shapes if (s, cond) in sds]
        # a column measured on only some of the shapes says so (its mean is over those)
        have = {m: sum((s, cond, m) in res.by_key for s in shapes) for m in columns}
        cells = [means[m] if have[m] == len(shapes) else "–" if not have[m] else
                 f"{means[m]:.1f} ({have[m]} of {len(shapes)})" for m in columns]
        rows.append([cond, len(shapes), _target_text(kind, value), *cells,
                     "–" if not math.isfinite(hyb) else "yes" if hyb >= bar else f"no ({hyb - bar:+.1f})",
                     f"{max(spread):.2f} ({len(spread)} cases)" if spread else "–"])
    if not rows:
        return []
    header = ["condition", "shapes", "target F@1 %", *[_label(m) for m in columns], "met", "largest seed sd"]
    return ["## Targets of the default preset", "",
            "Mean F@1 % over the shapes that have both the hybrid and tuned Poisson (seed 0); `met` compares "
            "the hybrid's mean with the target. The seed spread is the largest sample sd of the hybrid's "
            "F@1 over the seeds run for a case of the condition (see \"Seed spread\").", "",
            markdown_table(header, rows, 1)]


def _stability_section(res: Results, every_seed: list[dict]) -> list[str]:
    """Cases that collapse (hybrid well below its own start or 3D-only) and cases whose seeds spread."""
    rows = []
    for (shape, cond, method) in sorted(res.by_key):
        if method != "hybrid":
            continue
        f = res.get(shape, cond, "hybrid", "f1")
        for ref in ("start", "3d_only"):
            g = res.get(shape, cond, ref, "f1")
            if math.isfinite(g) and f < g - COLLAPSE_POINTS:
                rows.append([shape, cond, f"below {_label(ref)}", f, g, f - g])
    sds = _seed_sds(every_seed)
    wide = [[s, c, n, m, sd] for (s, c), (m, sd, n) in sorted(sds.items()) if sd > SEED_SD_LIMIT]
    n_cases = sum(1 for k in res.by_key if k[2] == "hybrid")
    lines = ["## Stability", "",
             f"A case collapses when the hybrid ends more than {COLLAPSE_POINTS:g} F@1 points below its own start "
             f"mesh or its own 3D-only ablation; a case is unstable when its seeds spread by more than "
             f"{SEED_SD_LIMIT:g} points (sample sd)."]
    lines += ["", f"Collapses: {len(rows)} of {n_cases} cases" + (":" if rows else "."), ""]
    if rows:
        lines += [markdown_table(["shape", "condition", "what", "hybrid F@1", "reference F@1", "Δ"], rows, 3)]
    lines += [f"Cases with a seed sd above {SEED_SD_LIMIT:g}: {len(wide)} of {len(sds)} run with several seeds"
              + (":" if wide else "."), ""]
    if wide:
        lines += [markdown_table(["shape", "condition", "seeds", "mean F@1", "sd"], wide, 2)]
    return lines


#: F@1 points within which the claim's table counts a case as a tie of the hybrid and the better ablation.
TIE_BAND = 0.3


def _claim_over_seeds(every_seed: list[dict]) -> str | None:
    """One line: over every (shape, condition) run with several seeds, how often each seed's hybrid is ahead."""
    f1: dict[tuple[str, str, int, str], float] = {}
    for r in every_seed:
        if r.get("method") in ("hybrid", "3d_only", "3d_knn", "hybrid_knn") and "error" not in r and "f1" in r:
            f1[(r["shape"], r["condition"], int(r.get("seed", 0)), r["method"])] = float(r["f1"])  # newest kept
    runs = sorted({k[:3] for k in f1 if all((*k[:3], m) in f1 for m in ("hybrid", "3d_only", "3d_knn"))})
    seeds_of: dict[tuple[str, str], set[int]] = {}
    for s, c, seed in runs:
        seeds_of.setdefault((s, c), set()).add(seed)
    runs = [run for run in runs if len(seeds_of[run[:2]]) >= 2]
    if not runs:
        return None
    only = sum(f1[(*k, "hybrid")] > f1[(*k, "3d_only")] for k in runs)
    knn = sum(f1[(*k, "hybrid")] > f1[(*k, "3d_knn")] for k in runs)
    paired = [k for k in runs if (*k, "hybrid_knn") in f1]
    text = (f"Over the {len({k[:2] for k in runs})} cases run with several seeds ({len(runs)} runs, "
            f"seeds {', '.join(str(s) for s in sorted({k[2] for k in runs}))}): the hybrid is ahead of its 3D-only "
            f"ablation in **{only} of {len(runs)}** runs and of 3D-only + kNN mean in **{knn} of {len(runs)}**")
    if paired:
        ahead = sum(f1[(*k, "hybrid_knn")] > f1[(*k, "3d_knn")] for k in paired)
        text += f"; with the same kNN pass on both (`hybrid_knn` vs `3d_knn`) in **{ahead} of {len(paired)}**"
    return text + "."


def _claim_section(res: Results, every_seed: list[dict] | None = None) -> list[str]:
    """How often the hybrid is ahead of its 3D-only ablation and of 3D-only + kNN mean (the paper's claim)."""
    cases = [(s, c) for (s, c, m) in sorted(res.by_key) if m == "hybrid"]
    both = [(s, c) for s, c in cases if all((s, c, m) in res.by_key for m in ("3d_only", "3d_knn"))]
    if not both:
        return []
    rows, total, gaps_of = [], [0, 0, 0, 0], {}
    for cond in dict.fromkeys(c for _, c in both):
        here = [s for s, c in both if c == cond]
        hyb = {s: res.get(s, cond, "hybrid", "f1") for s in here}
        a = sum(hyb[s] > res.get(s, cond, "3d_only", "f1") for s in here)
        b = sum(hyb[s] > res.get(s, cond, "3d_knn", "f1") for s in here)
        best = {s: max(res.get(s, cond, "3d_only", "f1"), res.get(s, cond, "3d_knn", "f1")) for s in here}
        ab = sum(hyb[s] > best[s] for s in here)
        # level: the same F@1 % as the better ablation to the table's two decimals (most of them 100.00)
        level = sum(hyb[s] <= best[s] and round(hyb[s], 2) == round(best[s], 2) for s in here)
        gaps = [hyb[s] - best[s] for s in here]
        rows.append([cond, len(here), a, b, ab, level, statistics.median(gaps),
                     sum(abs(g) <= TIE_BAND for g in gaps)])
        total = [total[0] + a, total[1] + b, total[2] + ab, total[3] + level]
        gaps_of[cond] = gaps
    all_gaps = [g for gaps in gaps_of.values() for g in gaps]
    rows.append(["**all**", len(both), *total, statistics.median(all_gaps), sum(abs(g) <= TIE_BAND for g in all_gaps)])
    share = 100.0 * total[2] / len(both)
    lines = ["## The paper's claim: the 2D prior adds to the 3D prior", "",
             f"Cases (shape, condition, seed 0) where the hybrid's F@1 % is above its own 3D-only ablation, above "
             f"3D-only + kNN mean, and above both: **{total[2]} of {len(both)} ({share:.0f} %)**; level with the "
             f"better of the two (the same F@1 % to two decimals, not above it) on {total[3]} more."]
    inside = [r for r in rows[:-1] if r[0] in GRID_CONDITIONS]
    outside = [r for r in rows[:-1] if r[0] not in GRID_CONDITIONS]
    if inside and outside:
        n, ab = sum(r[1] for r in inside), sum(r[4] for r in inside)
        behind = [g for r in inside for g in gaps_of[r[0]] if g <= 0]
        lines += ["", f"On the acceptance grid's conditions alone ({', '.join(r[0] for r in inside)}): **{ab} of {n} "
                      f"({100.0 * ab / n:.0f} %)**; {', '.join(r[0] for r in outside)} measured beside it. Of the "
                      f"grid's {len(behind)} cases where the hybrid is not above both, "
                      f"{sum(g >= -TIE_BAND for g in behind)} are within {TIE_BAND:g} F@1 points of the better one."]
    lines += ["", f"*median Δ* is the median over the condition's cases of the hybrid's F@1 minus the better of the "
                  f"two ablations'; *within ±{TIE_BAND:g}* counts the cases whose difference is at most {TIE_BAND:g} "
                  f"F@1 points either way, which one seed cannot tell apart (\"Seed spread\" below)."]
    lines += ["", markdown_table(["condition", "cases", "ahead of 3D only", "ahead of 3D + kNN mean", "ahead of both",
                                  "level with the better", "median Δ", f"within ±{TIE_BAND:g}"], rows)]
    paired = [(s, c) for s, c in both if (s, c, "hybrid_knn") in res.by_key]
    if paired:  # the same final pass on both meshes: does the 2D prior still add?
        gain = [res.get(s, c, "hybrid_knn", "f1") - res.get(s, c, "3d_knn", "f1") for s, c in paired]
        ahead = sum(g > 0 for g in gain)
        lines += ["", f"With the same final kNN-mean pass on both meshes (`hybrid_knn` vs `3d_knn`), the hybrid is "
                      f"ahead on **{ahead} of {len(paired)}** cases (mean F@1 difference {statistics.fmean(gain):+.2f}, "
                      f"from {min(gain):+.2f} to {max(gain):+.2f})."]
    over = _claim_over_seeds(every_seed or [])
    if over:
        lines += ["", over]
    return lines


def ablation_base(name: str, preset: str, names: set[str]) -> str:
    """The preset an ablation ``name`` of ``preset`` is compared with: ``preset`` itself, or, for a
    change made on top of another ablation that has records (``preset[A;B]`` with ``preset[A]`` in
    ``names``), that ablation.

    Example: ``default[prior2d.final_knn=none;prior3d.channels=48]`` is the 48-channel variant of the
    default without its final kNN pass, compared with ``default[prior2d.final_knn=none]``. Of several
    such ablations the longest wins: ``preset[A;B;C]`` is compared with ``preset[A;B]`` if that has
    records, else with ``preset[A]``.
    """
    items = _changes(name, preset)
    for n in range(len(items) - 1, 0, -1):
        if (candidate := f"{preset}[{';'.join(items[:n])}]") in names:
            return candidate
    return preset


def _changes(name: str, preset: str) -> list[str]:
    """The ``stage.field=value`` items of an ablation name ``preset[a;b]``, in order."""
    return name.removeprefix(f"{preset}[").removesuffix("]").split(";")


def _ablation_section(all_records: list[dict], res: Results, preset: str, seed: int) -> list[str]:
    """Each ``<preset>[stage.field=value]`` preset (one departure undone) against the preset itself
    (or against the ablation it was made on, :func:`ablation_base`)."""
    names = sorted({name for r in all_records
                    if (name := str(r.get("preset", ""))) != preset and split_preset_name(name)[0] == preset})
    rows, per_case = [], []
    for name in names:
        abl = Results([r for r in all_records if r.get("preset") == name and r.get("seed", 0) == seed])
        base_name = ablation_base(name, preset, set(names))
        base = res if base_name == preset else Results(
            [r for r in all_records if r.get("preset") == base_name and r.get("seed", 0) == seed])
        items = _changes(name, preset)
        made_on = _changes(base_name, preset) if base_name != preset else []
        label = (f"`{';'.join(items)}`" if not made_on  # else: the ablation it was made on, then the change
                 else f"`{';'.join(items[len(made_on):])}` on `{';'.join(made_on)}`")
        for method in ("hybrid", "3d_only"):
            cases = [(s, c) for (s, c, m) in abl.by_key if m == method and (s, c, method) in base.by_key]
            if not cases:
                continue
            mine = [base.get(s, c, method, "f1") for s, c in cases]
            theirs = [abl.get(s, c, method, "f1") for s, c in cases]
            same = [same_machine(base.by_key[(s, c, method)], abl.by_key[(s, c, method)]) for s, c in cases]
            ahead = sum(a > b for a, b in zip(mine, theirs, strict=True))
            conds = ", ".join(dict.fromkeys(c for _, c in cases))
            rows.append([label, _label(method), len(cases), conds, nanmean(mine), nanmean(theirs),
                         nanmean(mine) - nanmean(theirs), f"{ahead}/{len(cases)}", f"{sum(same)}/{len(cases)}"])
            if method == "hybrid":
                per_case += [[label, s, c, a, b, "yes" if ok else "no"]
                             for (s, c), a, b, ok in zip(cases, mine, theirs, same, strict=True)]
    if not rows:
        return []
    return ["## Ablations: the default with one setting changed", "",
            f"Each row is the `{preset}` preset with one setting changed (a departure from the paper undone, or a variant such as fewer steps; `python -m benchmarks quality "
            "--set STAGE.FIELD=VALUE`, records under the preset name `"
            f"{preset}[STAGE.FIELD=VALUE]`), against `{preset}` itself on the same cases and seed: mean F@1 % of "
            f"both and on how many cases the unchanged one is ahead. A row `X` on `A` is a change X made on the "
            f"ablation A (records `{preset}[A;X]`: X measured while the default still had A's setting, "
            f"before it changed) and is compared with A, not with `{preset}`. *same CPU* counts the cases whose "
            f"two records were made on the same CPU model with the same torch kernels: the fits are chaotic "
            f"enough that the same code moves by several F@1 points from one CPU to another, so a row whose "
            f"cases were not all measured on one CPU is not a measurement of the change alone.", "",
            markdown_table(["change", "method", "cases", "conditions", "F@1 unchanged", "F@1 changed", "Δ",
                            "unchanged ahead", "same CPU"], rows, 2),
            "F@1 % of the hybrid per case:", "",
            markdown_table(["change", "shape", "condition", "unchanged", "changed", "same CPU"], per_case, 3)]


def same_machine(a: dict, b: dict) -> bool:
    """Whether two records were made on the same CPU model with the same torch kernels (``cpu_model``
    and ``cpu_capability``; a record that does not name one of them is not known to match)."""
    return all(a.get(k) is not None and a.get(k) == b.get(k) for k in ("cpu_model", "cpu_capability"))


def write_report(results: Path, out: Path, preset: str | None = None, seed: int | None = None) -> Path:
    """Write ``out/RESULTS.md`` and the PNG plots under ``out/results/``.

    Args:
        results: the JSON-lines file of :func:`benchmarks.quality.run_quality`.
        out: the docs folder.
        preset: only records of this preset (None: the most common one in the file).
        seed: the seed of the tables (None: the most common one of the preset; a record without
            a seed is seed 0). Every seed goes into the seed-spread table.

    Returns:
        The path of RESULTS.md.

    Raises:
        ValueError: if the file holds no records (of that preset).
    """
    all_records = read_records(results)
    if preset is None and all_records:
        preset = Counter(r.get("preset") for r in all_records).most_common(1)[0][0]
    every_seed = [r for r in all_records if r.get("preset") == preset]
    if not every_seed:
        raise ValueError(f"{results}: no results{f' of preset {preset!r}' if preset else ''} to report")
    if seed is None:
        seed = Counter(r.get("seed", 0) for r in every_seed).most_common(1)[0][0]
    records = [r for r in every_seed if r.get("seed", 0) == seed]
    if not records:
        raise ValueError(f"{results}: no results of preset {preset!r} with seed {seed}")
    # the earlier default's hybrid, kept in the records of '<preset>-v1', is one more row of the tables
    records = records + [{**r, "method": OLD_DEFAULT, "preset": preset} for r in all_records
                         if r.get("preset") == f"{preset}-v1" and r.get("method") == "hybrid" and r.get("seed", 0) == seed]
    res = Results(records)
    out = Path(out)
    plots = out / "results"
    first = res.records[0] if res.records else records[0]
    dates = sorted(r.get("date", "") for r in records)
    commands = list(dict.fromkeys(current_command(r.get("command", "?")) for r in records))
    lines = [
        "# dhsp-lite: quality benchmark",
        "",
        f"Generated {datetime.date.today().isoformat()} by `python -m benchmarks report` from "
        f"`{shown_path(results) or Path(results).name}` ({len(res.by_key)} results of `{preset}` at seed {seed}, "
        f"{len(res.records) - len(res.by_key)} older ones superseded by a rerun, {len(res.errors)} failures; "
        f"{len(all_records):,} records in the file, with the other seeds and the ablations). Scoring as in `docs/EVALUATION.md` "
        f"(GT frame with longest side 1; {_scoring(first)}).",
        "",
        f"- **preset**: `{preset}`; **seed** {seed} in every table but the seed spread",
        f"- **machine**: {first.get('platform')}, {first.get('cpu_count')} CPUs ({first.get('processor')}), "
        f"torch {first.get('torch')}, Python {first.get('python')}; one torch thread per case",
        "- **CPU models**: " + "; ".join(f"{m}: {n} results" for m, n in _cpu_models(res.by_key.values()).items()),
        f"- **run**: {dates[0]} … {dates[-1]}; commands:",
        *[f"  - `{c}`" for c in commands],
        "- **wall s** is each method's own time on one core (the pipeline methods include their shared "
        "3D-prior stage; the hybrid's excludes its texture stage). Cases ran two at a time on two "
        "cores shared with other work, so times are upper bounds.",
        "",
    ]
    conds_present = [c for c in CONDITIONS if c in {r["condition"] for r in res.records}]
    main_text, main_shapes, main_methods = _main_table(res, "clean") if "clean" in conds_present else ("", [], [])
    lines += ["## What this shows", ""]
    lines += _findings(res, conds_present) or ["(no hybrid results yet)"]
    lines += ["", "(ΔF@1 = hybrid − other, in F-score points, per shape then averaged; one seed per case, so a "
              "difference of a few points on one or two shapes is not evidence. Tuned Poisson picks its best "
              "setting per case with the ground truth, which no real user can: it is the strictest bar. "
              "NIQE on renders is noisy: compare it with the ground truth's own NIQE in the texture tables.)", ""]
    lines += _targets_section(res, every_seed) + [""]
    lines += _claim_section(res, every_seed) + [""]
    lines += _stability_section(res, every_seed) + [""]
    if main_text:
        lines += ["## Main table: clean input (25k points)", "",
                  f"Mean over {len(main_shapes)} shapes: {', '.join(main_shapes)}.", "", main_text,
                  "F@1 % per shape:", "", _per_shape(res, main_shapes, "clean", main_methods, "f1"),
                  "Chamfer distance per shape:", "", _per_shape(res, main_shapes, "clean", main_methods, "cd")]
    for c in conds_present:
        if c == "clean":
            continue
        c_text, c_shapes, c_methods = _main_table(res, c)
        if len(c_shapes) >= 3:  # a condition measured on many shapes gets its own main table
            lines += [f"## Main table: {c} ({_describe(c)})", "",
                      f"Mean over {len(c_shapes)} shapes: {', '.join(c_shapes)}.", "", c_text,
                      "F@1 % per shape:", "", _per_shape(res, c_shapes, c, c_methods, "f1"),
                      "Chamfer distance per shape:", "", _per_shape(res, c_shapes, c, c_methods, "cd"),
                      "Normal consistency per shape:", "", _per_shape(res, c_shapes, c, c_methods, "nc")]
    lines += ["## Screened Poisson: which setting won", "",
              "Tuned per case over `POISSON_SETTINGS` by F@1 % (an oracle choice: the strictest bar); "
              "the last column is the best single setting for the whole condition.", "",
              _poisson_settings(res, conds_present)]
    for c in ("clean", "color10"):
        tex = _texture_table(res, c) if c in conds_present else None
        if tex:
            lines += [f"## Texture ({c})", "", tex]
    drop = _texture_noise_table(res) if {"clean", "color10"} <= set(conds_present) else None
    if drop:
        lines += [drop]
    for title, conds, fname, xkey, xlabel, log_x in (
        ("Robustness to position noise", NOISE_CONDITIONS, "fscore_vs_noise.png", "noise", "noise σ (% of longest side)", False),
        ("Sparsity", SPARSITY_CONDITIONS, "sparsity.png", "n_points", "number of input points", True),
    ):
        present = [c for c in conds if c in conds_present]
        # a condition measured on few shapes would shrink the whole table to those shapes: list it apart
        floor = min(MIN_SWEEP_SHAPES, len(res.shapes("clean")))
        sweep_methods = res.methods(present, GEOMETRY_METHODS)
        complete = {c: res.common_shapes([c], sweep_methods) for c in present}
        thin = [c for c in present if c != "clean" and len(complete[c]) < floor]
        present = [c for c in present if c not in thin]
        if len(present) < 2:
            continue
        f_text, conds_used, methods, shapes = _sweep_table(res, present, "f1")
        if not shapes:
            continue
        cd_text = _sweep_table(res, present, "cd")[0]
        _plot_lines(res, conds_used, methods, shapes, xkey,
                    [("f1", "F-score@1 %"), ("cd", "Chamfer distance")], plots / fname, xlabel, log_x)
        lines += [f"## {title}", "", f"Mean over {len(shapes)} shapes: {', '.join(shapes)}.", "",
                  "F@1 %:", "", f_text, "Chamfer distance:", "", cd_text,
                  f"![{title}](results/{fname})", ""]
        if thin:
            lines += ["Not in this table (measured on fewer than "
                      f"{MIN_SWEEP_SHAPES} shapes so far): "
                      + ", ".join(f"{c} ({', '.join(complete[c]) or 'none complete'})" for c in thin) + ".", ""]
        for c in conds_used:
            if c != "clean":
                lines += [f"F@1 % per shape, {c}:", "", _per_shape(res, shapes, c, methods, "f1")]
    lines += _ablation_section(all_records, res, preset, seed)
    seeds = _seed_table(every_seed)
    if seeds:
        lines += ["## Seed spread", "",
                  "Cases run with more than one seed (`--seed`) on one CPU model: the seed changes the input "
                  "sample and every network's start. A difference between two methods smaller than this spread "
                  "is not evidence.",
                  "", seeds]
    # the first measurement of the alpha-wrap start: the earlier default (hull) against the same with
    # --init wrap, records of '<preset>-v1' and '<preset>-v1+wrap'
    old = f"{preset}-v1"
    wrap_records = [r for r in all_records if r.get("preset") == f"{old}+wrap" and r.get("seed", 0) == seed]
    if wrap_records:
        base = Results([r for r in all_records if r.get("preset") == old and r.get("seed", 0) == seed]
                       + [r for r in res.records if r["method"] == "hull"])
        init_text = _init_table(base, Results(wrap_records))
        if init_text:
            lines += ["## Start mesh: convex hull vs alpha wrap (first measured on the earlier default)", "",
                      f"The earlier default (`{old}`: the paper's convex-hull start, no seam limit) against the same "
                      f"with `--init wrap` (`{old}+wrap`): everything else equal (same seed, steps and faces). "
                      "`hull F@1` is the hull itself. These runs made the wrap the default start.", "", init_text]
    if res.errors:
        lines += ["## Failures", ""] + [f"- {r['shape']}/{r['condition']}/{r['method']}: {r['error']}" for r in res.errors]
    return write_keeping_notes(out / "RESULTS.md", "\n".join(lines))
