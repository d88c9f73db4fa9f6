"""The benchmarks of dhsp-lite: the quality grid against the peers, its report, and the speed scripts.

Run from the repository root (this folder is not installed with the package)::

    python -m benchmarks quality --preset default --jobs 2   # the grid -> docs/results/quality.jsonl
    python -m benchmarks report                               # -> docs/RESULTS.md and docs/results/*.png
    python -m benchmarks.bench_pipeline --help                # one script per measured question

:mod:`benchmarks.quality` runs the grid (one :func:`dhsp_lite.evaluation.methods.run_case` per case, records
appended and resumed), :mod:`benchmarks.report` writes the tables; the ``bench_*`` scripts each
measure one thing and write their table under ``docs/``. Every results file keeps one record
schema (:mod:`benchmarks.records`: case, method, date, command and machine first), checked as each
record is appended.
"""
