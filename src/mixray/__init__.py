"""mixray: physically based mixed-reality rendering of RGB-D captures with virtual objects.

Importing the package points Dr.Jit at a suitable libLLVM (>= 16) before drjit loads.
"""

from .backend import configure_llvm as _configure_llvm

_configure_llvm()

from .errors import InputError  # noqa: E402
from .pipeline import Frame, Renderer, render  # noqa: E402
from .scene import Scene, load_scene  # noqa: E402

__all__ = ["Frame", "InputError", "Renderer", "Scene", "load_scene", "render"]
__version__ = "0.1.0"
