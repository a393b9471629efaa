"""Shared fixtures and helpers for the consensus_mj tests."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from consensus_mj import load_scenario
from consensus_mj.spec.setup import realize

ROOT = Path(__file__).resolve().parent.parent
# Tests never read or write a user cache (sim/eigenstore.py); tests that want one set their own.
os.environ["CONSENSUS_MJ_CACHE_DIR"] = "off"


@pytest.fixture(scope="session")
def paper_setup():
    """The DOBC paper scenario with its seeded values drawn."""
    return realize(load_scenario("paper-case2-dobc"))


def run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """Run ``python -m consensus_mj ARGS`` in ``cwd``; capture text output."""
    return subprocess.run(
        [sys.executable, "-m", "consensus_mj", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )


def complex_hurwitz(coefficients: np.ndarray) -> bool:
    """All roots of a (complex) polynomial strictly in the left half plane."""
    return bool(np.all(np.roots(coefficients).real < 0))


def require_gl() -> None:
    """Skip the test unless MuJoCo can render offscreen here (the reason: probe's one line)."""
    from consensus_mj.io.video import RenderFailed, probe

    try:
        probe()
    except RenderFailed as error:
        pytest.skip(str(error))
