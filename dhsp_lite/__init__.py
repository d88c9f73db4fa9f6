"""dhsp-lite: colored point cloud -> textured mesh with the Deep Hybrid Self-Prior.

The stages live in small modules, one concern each (``config``, ``io``, ...);
import the named functions you need from them.
"""

__version__ = "0.1.0"
