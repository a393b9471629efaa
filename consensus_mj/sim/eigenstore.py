"""Eigenvalues of ``L + B`` for the proof stage: memory, then disk, then computed (in parallel).

The dense eigenvalues of a large team's ``L + B`` dominate a run's set-up
(about 0.6 s per 1000-agent mode on this class of machine). They depend only
on the graph, so they are computed once per distinct graph: in memory for
the process (:mod:`consensus_mj.model.analysis`), and for graphs of at least
``DISK_MIN_AGENTS`` agents also on disk, keyed by the graph's content
(sha256 of its size, edges, weights and pinning), so that the next run of the
same scenario and seed skips them. Missing ones are computed in threads
(LAPACK releases the GIL), while the calling thread stays responsive to signals. The cache directory is
``$CONSENSUS_MJ_CACHE_DIR`` (default ``~/.cache/consensus_mj``); set it to
``off`` to disable the disk cache. A cache may make a run faster; it must
never change a verdict: a file is used only if it reads back as the
expected array, every value is finite, and its sum and sum of squares match
the graph's (``sum lambda = trace(L_bar)``, ``sum lambda^2 =
trace(L_bar^2)``, both cheap on the sparse matrix); anything else is
recomputed and rewritten.
"""

from __future__ import annotations

import os
import tempfile
import threading
from pathlib import Path

import numpy as np

from ..model import analysis
from ..model.topology import Graph

__all__ = ["ensure_eigenvalues", "cache_dir", "DISK_MIN_AGENTS"]

DISK_MIN_AGENTS = 200
_FORMAT = "v1"  # bump when the stored layout changes


def cache_dir() -> Path | None:
    """Where eigenvalues are kept on disk, or None when disabled (an empty or relative XDG_CACHE_HOME is ignored)."""
    configured = os.environ.get("CONSENSUS_MJ_CACHE_DIR")
    if configured is not None and configured.strip().lower() in ("", "off", "0", "none"):
        return None
    if configured:
        return Path(configured) / "eigenvalues"
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache"  # the XDG spec: relative is invalid
    return base / "consensus_mj" / "eigenvalues"


def _consistent(eig: np.ndarray, graph: Graph) -> bool:
    """Cheap invariants of ``L_bar``'s spectrum: finite, and the traces of ``L_bar``, its square and its cube.

    Computed eigenvalues meet them to rounding (``1e-10 n rho^k`` with ``rho``
    the row-sum bound on the spectral radius); a tampered or corrupted file does not.
    """
    if eig.shape != (graph.n_agents,) or not np.all(np.isfinite(eig)):
        return False
    L = graph.pinned_laplacian
    rho = max(1.0, float(np.abs(L).sum(axis=1).max()))
    traces = (float(L.diagonal().sum()), float(L.multiply(L.T).sum()), float((L @ L).multiply(L.T).sum()))
    for k, trace in enumerate(traces, start=1):
        moment = complex((eig**k).sum())
        tol = 1e-10 * graph.n_agents * rho**k
        if abs(moment.real - trace) > tol or abs(moment.imag) > tol:
            return False
    return True


def _path(directory: Path, graph: Graph) -> Path:
    return directory / f"{_FORMAT}-{np.__version__}-{analysis.graph_key(graph)}.npy"


def _load(path: Path, n_agents: int) -> np.ndarray | None:
    try:
        eig = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError):
        return None
    if eig.dtype != np.complex128 or eig.shape != (n_agents,):
        return None
    return eig


def _store(path: Path, eig: np.ndarray) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".eig.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as handle:
            np.save(handle, eig, allow_pickle=False)
        os.replace(tmp, path)
    except OSError:
        pass  # a cache that cannot be written is only slower


def _compute_in_background(graphs: list[Graph]) -> list[np.ndarray]:
    """Eigenvalues of each graph, computed in daemon threads while this thread stays responsive.

    The main thread only waits in short joins, so a signal handler runs
    within 50 ms (LAPACK itself cannot be interrupted, and daemon threads do
    not hold up the exit of an interrupted process).
    """
    results: list = [None] * len(graphs)
    pending = list(range(len(graphs)))
    lock = threading.Lock()

    def worker() -> None:
        while True:
            with lock:
                if not pending:
                    return
                i = pending.pop(0)
            try:
                results[i] = analysis.compute_pinned_laplacian_eigenvalues(graphs[i])
            except BaseException as error:  # noqa: BLE001 - re-raised in the caller's thread
                results[i] = error

    threads = [threading.Thread(target=worker, daemon=True, name=f"eig-{k}") for k in range(min(len(graphs), os.cpu_count() or 1))]
    for thread in threads:
        thread.start()
    for thread in threads:
        while thread.is_alive():
            thread.join(0.05)
    for value in results:
        if isinstance(value, BaseException):
            raise value
    return results


def ensure_eigenvalues(graphs: tuple[Graph, ...] | list[Graph]) -> None:
    """Make :func:`~consensus_mj.model.analysis.pinned_laplacian_eigenvalues` cheap for every graph."""
    if all(analysis.cached_eigenvalues(graph) is not None for graph in graphs):
        return  # in memory already (a sweep's points share their graphs): no look at the disk
    missing: dict[str, Graph] = {}
    directory = cache_dir()
    for graph in graphs:
        if analysis.cached_eigenvalues(graph) is not None:
            continue
        if directory is not None and graph.n_agents >= DISK_MIN_AGENTS:
            eig = _load(_path(directory, graph), graph.n_agents)
            if eig is not None and _consistent(eig, graph):
                analysis.remember_eigenvalues(graph, eig)
                continue
        missing.setdefault(analysis.graph_key(graph), graph)
    todo = list(missing.values())
    if not todo:
        return
    if max(g.n_agents for g in todo) < DISK_MIN_AGENTS:
        computed = [analysis.compute_pinned_laplacian_eigenvalues(g) for g in todo]
    else:
        computed = _compute_in_background(todo)
    for graph, eig in zip(todo, computed):
        eig = analysis.remember_eigenvalues(graph, eig)
        if directory is not None and graph.n_agents >= DISK_MIN_AGENTS:
            _store(_path(directory, graph), eig)
    for graph in graphs:  # equal graphs share the computed array
        analysis.pinned_laplacian_eigenvalues(graph)
