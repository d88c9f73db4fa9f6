"""Test-suite settings.

- The notebooks and tests run at the ``ci`` preset unless ``DHSP_PRESET`` says otherwise.
- One intra-op thread unless ``OMP_NUM_THREADS`` says otherwise: the suite's kernels are small,
  and on a 2-core machine two torch threads ran 2-4x slower than one as soon as anything else
  used the CPU (measured: a ci 3D-prior step 0.30 s with 1 thread vs 0.68-1.02 s with 2).

nbval starts the notebook kernels and the CLI tests start ``dhsp-lite`` from this process, so
they inherit both variables. This file is imported before any test imports torch.
"""

import os

os.environ.setdefault("DHSP_PRESET", "ci")
os.environ.setdefault("OMP_NUM_THREADS", "1")
