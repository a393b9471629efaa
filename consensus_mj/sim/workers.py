"""Where a sweep's local worker processes come from: a forkserver that imports the package once (standard library only).

Each worker is forked from a server process that has imported
:data:`PRELOAD` (numpy, scipy, MuJoCo and this package: about half a second
of imports), so a worker starts in milliseconds with everything loaded, and
the imports are paid once per sweep instead of once per worker.
:func:`start_worker_server` starts that server early: the ``sweep`` command
calls it before it imports anything heavy itself, so that the server's
imports and the command's own run on the two cores at once. This module
imports only the standard library, so calling it costs the command nothing.

The server must import the modules the driver runs, not others of the same
name: Python 3.11's forkserver imports its preload list with its own
``sys.path``, whose first entry is the working directory (a checkout of
another version there would be imported instead). The server is therefore
started with ``PYTHONSAFEPATH`` (no working directory) and ``PYTHONPATH`` set
to the driver's ``sys.path``, and each worker checks that its package is the
driver's (:func:`check_package`).

No worker imports the driver's main module: the server adopts its name
before it forks one (:mod:`consensus_mj.sim.workermain`), so a study script
without an ``if __name__ == "__main__":`` guard, or one read from stdin,
sweeps with several workers like any other caller.
"""

from __future__ import annotations

import errno
import json
import multiprocessing
import os
import select
import sys
import threading
import time
from multiprocessing import spawn
from multiprocessing.context import BaseContext

from .workermain import ENV as DRIVER_MAIN_ENV

__all__ = ["PRELOAD", "worker_context", "start_worker_server", "driver_main", "package_file", "check_package", "exit_with"]

PRELOAD = ("consensus_mj.sim.workermain", "consensus_mj.sim.sweep", "consensus_mj.plants.mujoco", "consensus_mj.control.compiled")


def worker_context() -> BaseContext:
    """The start method of worker processes: forkserver (with :data:`PRELOAD`) where available, else spawn."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(list(PRELOAD))  # read when the server starts (once per process)
        return context
    return multiprocessing.get_context("spawn")


def start_worker_server() -> None:
    """Start the forkserver now, importing :data:`PRELOAD` from the driver's ``sys.path``; no-op without forkserver."""
    context = worker_context()
    if context.get_start_method() != "forkserver":
        return
    from multiprocessing import forkserver

    quiet_tracker()
    names = ("PYTHONSAFEPATH", "PYTHONPATH", DRIVER_MAIN_ENV)
    saved = {name: os.environ.get(name) for name in names}
    os.environ["PYTHONSAFEPATH"] = "1"
    os.environ["PYTHONPATH"] = os.pathsep.join(os.path.abspath(entry or os.curdir) for entry in sys.path)
    os.environ[DRIVER_MAIN_ENV] = json.dumps(driver_main())
    try:
        forkserver.ensure_running()  # spawns the server (if not running) with this environment, and returns
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def driver_main() -> dict[str, str | None]:
    """The main module a worker would import first, as multiprocessing names it: ``{"path": ..., "name": ...}``.

    The forkserver adopts it (:mod:`consensus_mj.sim.workermain`), so that no
    worker runs the driver's script again (or fails on ``<stdin>``).
    """
    data = spawn.get_preparation_data("consensus-mj-sweep")
    return {"path": data.get("init_main_from_path"), "name": data.get("init_main_from_name")}


# A sweep killed by SIGKILL cannot release its pool's semaphores: multiprocessing's resource tracker frees them
# and warns about each kind ("resource_tracker: There appear to be 10 leaked semaphore objects ..."), two lines
# on the user's terminal after the shell's "Killed". The freeing is right; the warning is noise.
TRACKER_QUIET = "ignore:resource_tracker:UserWarning"


def quiet_tracker() -> None:
    """Start the resource tracker (and what it starts) with :data:`TRACKER_QUIET`: it reads this process's ``-W``."""
    if TRACKER_QUIET not in sys.warnoptions:
        sys.warnoptions.append(TRACKER_QUIET)


def package_file() -> str:
    """Where this process imported the package from."""
    return os.path.abspath(sys.modules["consensus_mj"].__file__ or "")


def check_package(expected: str) -> None:
    """In a worker: the package is the driver's (``expected``: its :func:`package_file`), or RuntimeError."""
    found = package_file()
    if found != expected:
        raise RuntimeError(f"a sweep worker imported consensus_mj from {found}, the driver from {expected}")


def exit_with(driver: int) -> None:
    """In a worker: exit as soon as the ``driver`` process is gone (a daemon thread waits on it).

    A driver killed by SIGKILL cannot stop its workers, and a worker forked
    by the forkserver is not its child: it would live on, computing a batch
    nobody reads. The thread waits on a pidfd of the driver (Linux); where
    there is none it looks every second.
    """
    threading.Thread(target=_wait_then_exit, args=(driver,), name="driver-watch", daemon=True).start()


def _wait_then_exit(driver: int) -> None:
    try:
        fd = os.pidfd_open(driver)
    except ProcessLookupError:  # gone already
        os._exit(1)
    except (AttributeError, OSError):  # no pidfd here: look every second
        while _alive(driver):
            time.sleep(1.0)
        os._exit(1)
    select.select([fd], [], [])  # readable when the driver has exited
    os._exit(1)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except OSError as error:
        return error.errno == errno.EPERM  # exists, someone else's
    return True
