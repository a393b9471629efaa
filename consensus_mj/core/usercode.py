"""Calling a user's code (``controller.law = "python"``): whatever it raises or exits with is one line, exit 2.

User code is a hostile party: its module's import, its factory, its
``linear_map`` and every method of its controller are called through
:func:`call_user`, which turns any exception, ``BaseException`` included
(``SystemExit`` from ``sys.exit(0)``, ``KeyboardInterrupt``,
``MemoryError``, ``GeneratorExit``), into one
:class:`~consensus_mj.core.errors.UserCodeError` naming what was called and
what it did.

Two exceptions pass through unchanged, because they are not the user's doing:

- :class:`~consensus_mj.core.errors.Interrupted`, which the command's own
  signal handler raises (a real SIGINT / SIGTERM is an orderly stop, exit 130
  / 143, even while user code runs);
- ``KeyboardInterrupt`` where Python's default SIGINT handler is installed
  (a program embedding the Python API): there a Ctrl-C and a
  ``raise KeyboardInterrupt`` cannot be told apart, and the embedding
  program's Ctrl-C must keep working. Under ``consensus-mj`` (whose handler
  raises ``Interrupted``) and in sweep workers (which ignore SIGINT) a
  ``KeyboardInterrupt`` can only come from the user's code.
"""

from __future__ import annotations

import signal
from collections.abc import Callable
from typing import Any, TypeVar

from .errors import Interrupted, UserCodeError

__all__ = ["call_user", "one_line"]

T = TypeVar("T")


def one_line(text: object, limit: int = 300) -> str:
    """``text`` on one line (whitespace runs collapsed), cut at ``limit`` characters."""
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _real_interrupt() -> bool:
    """A KeyboardInterrupt may be a real Ctrl-C: Python's default SIGINT handler is the one installed."""
    try:
        return signal.getsignal(signal.SIGINT) is signal.default_int_handler
    except (ValueError, OSError):  # pragma: no cover - no signal support here
        return False


def _what_it_did(error: BaseException) -> str:
    if isinstance(error, SystemExit):
        return f"called sys.exit({error.code!r})"
    if isinstance(error, KeyboardInterrupt):
        return "raised KeyboardInterrupt"
    if isinstance(error, MemoryError):
        return "ran out of memory (MemoryError)"
    text = one_line(error)
    return f"raised {type(error).__name__}" + (f": {text}" if text else "")


def call_user(what: str, function: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """``function(*args, **kwargs)``; any exception it raises becomes one :class:`UserCodeError`.

    Parameters
    ----------
    what : str
        What is called, as the message names it: ``"<file>: controller.object: mod:Law.update(k=12)"``.

    Raises
    ------
    UserCodeError
        ``"<what> <raised TypeError: ...|called sys.exit(3)|...>"``.
    Interrupted
        A signal the command's handler turned into an orderly stop (passed through).
    """
    try:
        return function(*args, **kwargs)
    except Interrupted:
        raise
    except UserCodeError:
        raise  # already one line (a nested guarded call)
    except KeyboardInterrupt:
        if _real_interrupt():
            raise
        raise UserCodeError(f"{what} raised KeyboardInterrupt (not a signal: the law raised it)") from None
    except BaseException as error:  # noqa: BLE001 - user code: everything it does is its own failure
        raise UserCodeError(f"{what} {_what_it_did(error)}") from None
