"""The tests write TOML with the package's own writer (``consensus_mj.spec.points.toml_dumps``)."""

from __future__ import annotations

from consensus_mj.spec.points import toml_dumps as dumps

__all__ = ["dumps"]
