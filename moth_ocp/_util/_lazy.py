"""Names of a package imported on first use (PEP 562), for the parts that load heavy libraries."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Iterable
from typing import Any

__all__ = ["lazy_getattr"]


def lazy_getattr(package: str, submodule: str, names: Iterable[str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` for ``package`` that imports ``names`` from its ``submodule`` (for
    example ``"._model"``) when one is first looked up; the name is then a plain attribute of the
    package.  Any other name raises AttributeError, as for a module without one."""
    lazy = frozenset(names)

    def __getattr__(name: str) -> Any:
        if name not in lazy:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(submodule, package), name)
        setattr(sys.modules[package], name, value)  # the next lookup is a plain attribute
        return value

    return __getattr__
