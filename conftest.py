"""Test-suite settings: the notebooks and tests run at the ``ci`` preset unless told otherwise.

nbval starts the notebook kernels from this process, so they inherit the variable.
"""

import os

os.environ.setdefault("DHSP_PRESET", "ci")
