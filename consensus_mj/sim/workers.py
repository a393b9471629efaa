"""Where a sweep's local worker processes come from: a forkserver that imports the package once (standard library only).

Each worker is forked from a server process that has imported
:data:`PRELOAD` (numpy, scipy, MuJoCo and this package: about half a second
of imports), so a worker starts in milliseconds with everything loaded, and
the imports are paid once per sweep instead of once per worker.
:func:`start_worker_server` starts that server early: the ``sweep`` command
calls it before it imports anything heavy itself, so that the server's
imports and the command's own run on the two cores at once. This module
imports only the standard library, so calling it costs the command nothing.
"""

from __future__ import annotations

import multiprocessing
from multiprocessing.context import BaseContext

__all__ = ["PRELOAD", "worker_context", "start_worker_server"]

PRELOAD = ("consensus_mj.sim.sweep", "consensus_mj.plants.mujoco", "consensus_mj.control.compiled")


def worker_context() -> BaseContext:
    """The start method of worker processes: forkserver (with :data:`PRELOAD`) where available, else spawn."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(list(PRELOAD))  # read when the server starts (once per process)
        return context
    return multiprocessing.get_context("spawn")


def start_worker_server() -> None:
    """Start the forkserver now (it imports :data:`PRELOAD` in its own process); no-op without forkserver."""
    context = worker_context()
    if context.get_start_method() == "forkserver":
        from multiprocessing import forkserver

        forkserver.ensure_running()
