"""mixray: physically based mixed-reality rendering of RGB-D captures with virtual objects.

Importing the package points Dr.Jit at a suitable libLLVM (>= 16) before drjit loads; the
public names are imported on first use, so that ``mixray --help`` starts without Mitsuba.
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version

from .backend import configure_llvm as _configure_llvm

_configure_llvm()

try:
    __version__ = version("mixray")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

_PUBLIC = {
    "Frame": "mixray.render.pipeline",
    "Renderer": "mixray.render.pipeline",
    "render": "mixray.render.pipeline",
    "Scene": "mixray.io.scene_file",
    "load_scene": "mixray.io.scene_file",
    "InputError": "mixray.errors",
    "demo_scene_path": "mixray.io.bundled",
}
__all__ = [*_PUBLIC, "__version__"]


def __getattr__(name: str):
    if name in _PUBLIC:
        return getattr(import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'mixray' has no attribute {name!r}")
