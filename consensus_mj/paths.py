"""Where the bundled scenarios and MJCF models live (top of the checkout)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["repository_root", "scenarios_dir", "models_dir", "bundled_scenario"]


def repository_root() -> Path:
    """The checkout holding ``consensus_mj/``, ``scenarios/`` and ``models/``."""
    return Path(__file__).resolve().parent.parent


def scenarios_dir() -> Path:
    return repository_root() / "scenarios"


def models_dir() -> Path:
    return repository_root() / "models"


def bundled_scenario(name: str) -> Path | None:
    """Path of ``scenarios/<name>.toml`` if it exists."""
    path = scenarios_dir() / f"{name}.toml"
    return path if path.is_file() else None
