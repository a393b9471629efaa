"""Imported first by the sweep's forkserver: the driver's main module counts as already imported (standard library only).

A worker that multiprocessing starts by forkserver (or spawn) first imports
the driver's main module, as ``__mp_main__``, so that functions defined
there can be unpickled: a study script without an
``if __name__ == "__main__":`` guard would then run its whole top level
again in every worker (and a script read from stdin, ``python - <<EOF``,
cannot be imported at all: ``FileNotFoundError: .../<stdin>``). The sweep's
workers need nothing from the driver's main module (their tasks and
initializer live in this package), so the server, before it forks any worker,
marks that module as the one it already runs: multiprocessing skips the
import when the current ``__main__`` has the driver's file (or module name).
:func:`consensus_mj.sim.workers.start_worker_server` passes the driver's main
module in the environment variable :data:`ENV`, which is removed here.
"""

from __future__ import annotations

import importlib.machinery
import json
import os
import sys

__all__ = ["ENV", "adopt_driver_main"]

ENV = "CONSENSUS_MJ_DRIVER_MAIN"


def adopt_driver_main() -> None:
    """Give this process's ``__main__`` the driver's main file or module name (from :data:`ENV`); no-op without it."""
    text = os.environ.pop(ENV, None)
    if not text:
        return
    main = sys.modules["__main__"]
    driver = json.loads(text)
    if driver.get("path") is not None:
        main.__file__ = driver["path"]  # multiprocessing.spawn._fixup_main_from_path returns on this file
    if driver.get("name") is not None:  # python -m: _fixup_main_from_name returns on this spec's name
        main.__spec__ = importlib.machinery.ModuleSpec(driver["name"], None)


adopt_driver_main()
