"""Names a package hands on from its submodules, imported on first use (PEP 562).

A package's face (``ident``, ``ident.model``, ``ident.session``) re-exports a few public
names without importing the modules that define them, so importing the package stays
light (no pinocchio, pandas or matplotlib until a name is used)::

    __getattr__, __dir__ = lazy_exports(__name__, {"load_robot": "ident.model.robot"})

A mapping value ``"module:attr"`` exports ``attr`` of ``module`` under another name; a
value naming the package's own submodule (``"ident.model"`` for ``model``) exports the
module itself, so ``import ident; ident.model.load(...)`` works without importing it.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping
from importlib import import_module
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(
    package: str, names: Mapping[str, str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of ``package`` for ``names`` (public name ->
    ``"module"`` or ``"module:attr"``). A value once imported is cached in the package."""

    def __getattr__(name: str) -> Any:
        target = names.get(name)
        if target is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        module, _, attr = target.partition(":")
        if module == f"{package}.{name}":  # a subpackage or submodule itself
            value = import_module(module)
        else:
            value = getattr(import_module(module), attr or name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(names))

    return __getattr__, __dir__
