"""A user's law (``controller.law = "python"``): import the factory named by ``controller.object``.

``controller.object = "package.module:factory"`` names a callable (a class or
a function) that is called as ``factory(loops, references)`` with one
:class:`~consensus_mj.model.closedloop.CompiledLoop` and one
:class:`~consensus_mj.model.reference.Reference` per team (the graphs, the
schedule, ``h``) and returns an object implementing
:class:`~consensus_mj.control.protocol.Controller`. **This imports and runs
the user's code**, in this process and in every sweep worker.

If the factory has an attribute ``linear_map(spec)`` returning a
:class:`~consensus_mj.model.law.LinearMap`, the law is compiled from it and
certified and gated like the built-in laws, and the controller is checked to
execute that map at every sample (:mod:`consensus_mj.sim.usercode`); otherwise its certificate says
"not covered" and the gate refuses it unless ``--allow-unproven``.

The module is looked up on ``sys.path``, then in the scenario file's folder.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import Any

from ..core.errors import BadInput
from ..core.usercode import call_user, one_line
from ..spec.schema import Scenario

__all__ = ["load_user_law"]

_LOADED: dict[tuple[str, str], Any] = {}


def _import(module: str, folder: Path | None) -> Any:
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as error:
        if folder is None or error.name != module.split(".")[0]:
            raise
    sys.path.insert(0, str(folder))
    try:
        return importlib.import_module(module)
    finally:
        sys.path.remove(str(folder))


def _import_or_error(module: str, folder: Path | None) -> tuple[Any, ImportError | None]:
    """The module, or the ImportError that says it cannot be found or imported (anything else is the module's own)."""
    try:
        return _import(module, folder), None
    except ImportError as error:
        return None, error


def load_user_law(scenario: Scenario) -> Any:
    """The factory named by ``controller.object`` (imported once per process).

    The import runs through :func:`~consensus_mj.core.usercode.call_user`: an
    exception or ``sys.exit`` at import is one line.

    Raises
    ------
    BadInput
        The module cannot be imported, the attribute is missing or not callable (one line).
    """
    name = scenario.controller.object
    if name is None:
        raise BadInput(f"{scenario.source}: controller.object: missing (law 'python' needs 'module:factory')")
    folder = scenario._base_dir
    key = (name, str(folder))
    if key in _LOADED:
        return _LOADED[key]
    module_name, _, attribute = name.partition(":")
    what = f"{scenario.source}: controller.object: importing {module_name!r}"
    target, failed = call_user(what, _import_or_error, module_name, folder)
    if failed is not None:
        raise BadInput(f"{scenario.source}: controller.object: cannot import {module_name!r} "
                       f"({type(failed).__name__}: {one_line(failed)})")
    for part in attribute.split("."):
        if not call_user(f"{what}: looking up {attribute!r}", hasattr, target, part):
            raise BadInput(f"{scenario.source}: controller.object: module {module_name!r} has no {attribute!r}")
        target = call_user(f"{what}: looking up {attribute!r}", getattr, target, part)
    if not callable(target):
        raise BadInput(f"{scenario.source}: controller.object: {name} is not callable (expected a Controller factory)")
    _LOADED[key] = target
    return target
