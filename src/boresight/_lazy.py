"""A package's public names imported on first use (PEP 562): ``boresight.io`` and ``boresight.pipeline`` stay light,
so a module of theirs imported on its own (``boresight.io.plain_csv``) does not import pandas through them."""

from __future__ import annotations

import importlib

__all__ = ["lazy_names"]


def lazy_names(package: str, where: dict, module_globals: dict):
    """(``__getattr__``, ``__dir__``) for *package* whose public name → submodule map is *where*."""

    def __getattr__(name):
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(f"{package}.{where[name]}"), name)

    def __dir__():
        return sorted(set(module_globals) | set(where))

    return __getattr__, __dir__
