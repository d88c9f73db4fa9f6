"""Evaluation and baselines (the paper's Sec. 4): inputs, metrics, renders, peers, the comparison.

- ``conditions``: the evaluation's inputs (a shape under a condition such as ``noise2``, ``pts1k``).
- ``metrics``: Chamfer, F-score, normal consistency, EMD; PSNR and SSIM of renders.
- ``render``: the renderer behind the render metrics and pictures; surface colours.
- ``niqe``: the no-reference image quality score.
- ``peers``: the classical baselines (screened Poisson, APSS).
- ``smoothing``: the smoothing and kNN-mean passes behind the P2M-S and ``*_knn`` rows.
- ``methods``: ``run_case``, every method of the comparison on one input, scored.
- ``tables``: plain-text and Markdown tables.
"""
