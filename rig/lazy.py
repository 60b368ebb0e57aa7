"""Package faces that import on first use (PEP 562).

A package's ``__init__`` maps each public name to the module that defines it; the module is
imported when the name is first read, so importing a package costs nothing until it is used
(``rig --help`` imports no numpy). `lazy_exports` makes the two module hooks.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable


def lazy_exports(
    package: str, exports: dict[str, str], namespace: dict
) -> tuple[Callable[[str], object], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package``: a name of ``exports`` (name -> module) is
    imported from its module when first read and kept in ``namespace`` (the package's globals)."""

    def __getattr__(name: str) -> object:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted({*namespace, *exports})

    return __getattr__, __dir__
