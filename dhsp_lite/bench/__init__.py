"""Benchmarks of dhsp-lite against its peers (``docs/EVALUATION.md``), and their report.

``python -m dhsp_lite.bench quality`` runs every method on (shape, condition) cases and appends
one JSON line per result to ``docs/results/quality.jsonl``; ``python -m dhsp_lite.bench report``
turns that file into ``docs/RESULTS.md`` and the plots in ``docs/results/``.
"""

from dhsp_lite.bench.cases import CONDITIONS, Condition, available_shapes, load_gt, make_input
from dhsp_lite.bench.quality import METHODS, ScoreConfig, read_records, run_case, run_quality

__all__ = [
    "CONDITIONS",
    "Condition",
    "METHODS",
    "ScoreConfig",
    "available_shapes",
    "load_gt",
    "make_input",
    "read_records",
    "run_case",
    "run_quality",
]
