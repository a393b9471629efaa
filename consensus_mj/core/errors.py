"""The error hierarchy: every failure the commands report maps to one exit code.

=====================  =====  ==============================================
class                  exit   meaning
=====================  =====  ==============================================
:class:`BadInput`      2      a file, flag or argument is wrong; nothing was written
:class:`UserCodeError`  2     a user's law (``controller.object``) raised, exited or returned what cannot run
:class:`MissingEnvironment`  2  an extra, GL or a scheduler is missing; checked before any work
:class:`WriteFault`    1      a file could not be written; what was complete is kept
:class:`WorkerLost`    1      a sweep's worker process died; the rows done are kept
:class:`Interrupted`   130/143  SIGINT / SIGTERM: an orderly stop
=====================  =====  ==============================================

Anything else reaching a command's last-resort handler is one line, exit 1.
Messages are one line: file (or flag) and key first, then what was expected.
"""

from __future__ import annotations

__all__ = ["ConsensusError", "BadInput", "UserCodeError", "MissingEnvironment", "WriteFault", "WorkerLost", "Interrupted", "EXIT_CODES", "exit_code",
           "missing_package"]


class ConsensusError(Exception):
    """Base of the package's errors; the message is one line."""

    exit_code = 1


class BadInput(ConsensusError, ValueError):
    """Bad input (a scenario file, a flag, an argument of the Python API): nothing was written."""

    exit_code = 2


class UserCodeError(BadInput):
    """A user's law (``controller.object``) raised, called ``sys.exit``, or returned what the loop cannot use.

    Exit 2 like any bad input: before the loop nothing is written; in the loop the run ends with status ``error``
    and its directory records it (:mod:`consensus_mj.core.usercode`).
    """


class MissingEnvironment(ConsensusError):
    """Something the work needs is not installed or not reachable (an extra, GL, a Dask scheduler)."""

    exit_code = 2


def missing_package(what: str, package: str, extra: str) -> MissingEnvironment:
    """The one install hint of the package: it works from a checkout, a wheel or an installed package alike."""
    return MissingEnvironment(f"{what} needs {package}: python -m pip install {package} "
                              f"(or install consensus_mj with its '{extra}' extra)")


class WriteFault(ConsensusError):
    """An output could not be written; outputs completed before it are kept."""

    exit_code = 1


class WorkerLost(ConsensusError):
    """A sweep's worker process died (killed, out of memory) or a Dask scheduler gave a batch up (``KilledWorker``).

    The sweep stops; the rows of the batches done are kept and ``--resume`` runs the rest.
    """

    exit_code = 1


class Interrupted(BaseException):
    """A signal stopped the work (a BaseException, like KeyboardInterrupt, so no ``except Exception`` swallows it)."""

    def __init__(self, signal_name: str = "SIGINT") -> None:
        super().__init__(signal_name)
        self.signal_name = signal_name

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.signal_name, 130)


EXIT_CODES = {"SIGINT": 130, "SIGTERM": 143}


def exit_code(error: BaseException) -> int:
    """The command's exit status for ``error`` (1 for anything not of this hierarchy)."""
    code = getattr(error, "exit_code", 1)
    return code if isinstance(code, int) else 1
