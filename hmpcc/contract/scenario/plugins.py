"""A user's own code named in a scenario: ``package.module:Name`` (docs/design.md §8).

`controller.kind` and `controller.predictor` take a built-in name or such a reference; the
scenario checks only its spelling (`is_reference`), so that the world, which never runs a
controller, need not import it.  `import_reference` imports it where it is used (a robot
process, the in-process loop) and where the launcher checks it before starting anything.

>>> is_reference("examples.lloyd:LloydController"), is_reference("lloyd")
(True, False)
>>> import_reference("collections:OrderedDict", "controller.kind").__name__
'OrderedDict'
>>> try:
...     import_reference("no_such_module_xyz:Thing", "controller.kind")
... except PluginError as e:
...     print(str(e)[:74])
controller.kind: cannot import 'no_such_module_xyz:Thing': No module named
"""

from __future__ import annotations

import importlib
import os
import re
import sys

_NAME = r"[A-Za-z_][A-Za-z0-9_]*"
_REFERENCE = re.compile(rf"{_NAME}(?:\.{_NAME})*:{_NAME}(?:\.{_NAME})*")
HINT = "a package.module:Name importable from the working directory or the installed packages"


class PluginError(ValueError):
    """A reference that cannot be imported or used; the message starts with the scenario key."""


def is_reference(text) -> bool:
    """Whether `text` is spelled ``package.module:Name`` (dotted identifiers, one colon)."""
    return isinstance(text, str) and _REFERENCE.fullmatch(text) is not None


def short_name(kind: str) -> str:
    """A label for folder names: a reference's Name (``LloydController``), else `kind`."""
    return kind.rpartition(":")[2] if is_reference(kind) else kind


def import_reference(reference: str, key: str):
    """The object `reference` (``package.module:Name``) names, imported; `key` is the scenario
    key that holds it (for the message).

    The working directory is importable, as with ``python -m``: a plain ``python launch.py``
    or the ``hmpcc`` console command would not otherwise see a module next to the user.
    Raises `PluginError` naming the key (never an ImportError).
    """
    if not is_reference(reference):
        raise PluginError(f"{key}: {reference!r} is not spelled package.module:Name")
    module_name, _, attr = reference.partition(":")
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.insert(0, cwd)
    try:
        obj = importlib.import_module(module_name)
    except ImportError as e:
        raise PluginError(f"{key}: cannot import {reference!r}: {e} ({HINT})") from None
    except Exception as e:  # noqa: BLE001 - the user's module failed while loading: say how
        raise PluginError(
            f"{key}: importing {module_name!r} failed: {type(e).__name__}: {e}"
        ) from None
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise PluginError(
                f"{key}: cannot import {reference!r}: module {module_name!r} has no {attr!r}"
            ) from None
    if not callable(obj):
        raise PluginError(f"{key}: {reference!r} is not a class or a function, it cannot be built")
    return obj


def check_dynamics(controller, kind: str, dynamics: str) -> None:
    """PluginError when the user's `controller` (the class or function `kind` names) declares
    the robot models it handles — a ``dynamics`` attribute, a tuple of names such as
    ``("single_integrator",)`` — and the scenario's `dynamics` is not one of them.  A controller
    that declares nothing is taken to handle every model."""
    declared = getattr(controller, "dynamics", None)
    if declared is None:
        return
    declared = (declared,) if isinstance(declared, str) else tuple(declared)
    if dynamics not in declared:
        raise PluginError(
            f"controller.kind: {kind} handles {' and '.join(declared)} robots only (its "
            f"`dynamics`), but the scenario's robots.dynamics is {dynamics!r}: choose a scenario "
            f"of those robots, --set robots.dynamics={declared[0]}, or a controller for "
            f"{dynamics} (docs/api.md, the state and input of each dynamics)")
