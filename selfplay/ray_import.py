"""The optional Ray extra: one place that imports it and says how to install it.

Ray is not a dependency of the default install (it pins its own gymnasium and weighs a few
hundred MB), so every module that needs it calls :func:`require_ray` first; without the
extra the user gets an ImportError that names the install command instead of a bare
``No module named 'ray'`` from deep inside a stack.
"""

from __future__ import annotations

import importlib
from types import ModuleType

INSTALL = "pip install 'crlirl[ray]'"


def require_ray(feature: str, module: str = "ray") -> ModuleType:
    """``import module`` (``ray`` or a submodule such as ``ray.rllib``), or an ImportError
    naming ``feature`` and the install command."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(f"{feature} needs Ray ({module} could not be imported: {exc}); "
                          f"install the extra with: {INSTALL}") from exc
