"""dhsp-lite: colored point cloud -> textured mesh with the Deep Hybrid Self-Prior.

One sub-package per stage of the paper's Fig. 2, small modules inside, one concern each:
``prior3d`` (the 3D self-prior), ``prior2d`` (UV maps and the 2D self-prior), ``texture``,
``evaluation`` (metrics, baselines, the comparison) and ``viewing`` (pictures); ``config``,
``io``, ``pipeline`` and ``cli`` at the top. Import the named functions you need from them, e.g.
``from dhsp_lite.prior3d.fit import fit_prior3d``.
"""

import os as _os

__version__ = "0.1.0"

#: MKL's conditional numerical reproducibility, set before torch's first MKL call. Without it MKL picks
#: its code paths at run time, and a fit's floats (and, the fits being chaotic, its F-score) differ from
#: the same fit with it (a tiny sweep: F@1 22.76 against 23.47). ``AUTO``: the fastest code path of this
#: CPU, the same on every run. A long-lived process can still, rarely, end a fit elsewhere (README,
#: "Determinism"). A value set by the user is kept; ``dhsp_lite`` imported after torch has already
#: computed with MKL cannot change it for that process.
_os.environ.setdefault("MKL_CBWR", "AUTO")
