"""Public names of a sub-package, imported from their modules on first use.

A package ``__init__`` lists its public names without importing the modules behind them, so
``import deepfusenet.training.run_info`` does not pull in TensorFlow through ``trainer``, while
``from deepfusenet.training import run_training`` still works.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from importlib import import_module
from typing import Any


def lazy_exports(
    package: str, exports: Mapping[str, str]
) -> tuple[list[str], Callable[[str], Any]]:
    """``(__all__, __getattr__)`` for ``package``.

    Parameters
    ----------
    package : the package's ``__name__``
    exports : public name -> the module of ``package`` that defines it

    Examples
    --------
    >>> __all__, __getattr__ = lazy_exports(__name__, {"RunInfo": "run_info"})  # doctest: +SKIP
    """

    def __getattr__(name: str) -> Any:
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(import_module(f"{package}.{exports[name]}"), name)

    return sorted(exports), __getattr__
