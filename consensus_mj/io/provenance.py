"""Where a run came from: package versions, platform, git commit, command line."""

from __future__ import annotations

import platform
import subprocess
from importlib import metadata
from pathlib import Path

__all__ = ["provenance", "git_commit"]

_DISTRIBUTIONS = {
    "consensus_mj": "consensus_mj",
    "mujoco": "mujoco",
    "numpy": "numpy",
    "scipy": "scipy",
    "rerun_sdk": "rerun-sdk",
}


def _version(distribution: str) -> str | None:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def git_commit() -> str | None:
    """HEAD of the git checkout holding this package, or None (e.g. an installed wheel)."""
    source = Path(__file__).resolve().parents[2]
    if not (source / ".git").exists():
        return None
    try:
        done = subprocess.run(
            ["git", "-C", str(source), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    commit = done.stdout.strip()
    return commit if done.returncode == 0 and len(commit) == 40 else None


def provenance(*, argv: list[str] | None, overrides: dict) -> dict:
    """The ``provenance`` section of ``metrics.json``.

    Parameters
    ----------
    argv : list of str or None
        The command line (None for API runs).
    overrides : dict
        Flags that changed the scenario (``seed``, ``duration``, ``plant``, ``dobc``).
    """
    info: dict = {name: _version(dist) for name, dist in _DISTRIBUTIONS.items()}
    info["python"] = platform.python_version()
    info["platform"] = platform.platform()
    info["git_commit"] = git_commit()
    info["argv"] = list(argv) if argv is not None else None
    info["overrides"] = dict(overrides)
    return info
