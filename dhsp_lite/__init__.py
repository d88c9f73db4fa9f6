"""dhsp-lite: colored point cloud -> textured mesh with the Deep Hybrid Self-Prior.

One sub-package per stage of the paper's Fig. 2, small modules inside, one concern each:
``prior3d`` (the 3D self-prior), ``prior2d`` (UV maps and the 2D self-prior), ``texture``,
``evaluation`` (metrics, baselines, the comparison) and ``viewing`` (pictures); ``config``,
``io``, ``pipeline`` and ``cli`` at the top. Import the named functions you need from them, e.g.
``from dhsp_lite.prior3d.fit import fit_prior3d``.
"""

__version__ = "0.1.0"
