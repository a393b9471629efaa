"""A bounded memo keyed by the identity of frozen objects (the sweep's shared sub-objects).

A sweep's points are copies of one scenario (``with_seed`` shares every
table but the seed), so the seed-independent parts of a run (explicit
graphs, the schedule, the compiled loop, a batch's structure) are functions
of objects that are *the same objects* from point to point. Keying on their
``id`` costs nothing, where hashing their content (a 6001-sample mode
sequence, the graphs' arrays) costs more than the work saved. The memo keeps
the key objects alive with the value, and a hit checks that every one is
still the object it was (an ``id`` may be reused once an object is gone), so
a hit is always the value of exactly these objects.

Only for immutable inputs (frozen models and dataclasses, read-only arrays):
the value must be a function of the objects, not of their mutable state.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from typing import Any, Generic, TypeVar

__all__ = ["IdentityMemo"]

V = TypeVar("V")


class IdentityMemo(Generic[V]):
    """``get(objects, extra, make)``: ``make()`` once per distinct (objects by identity, ``extra`` by value).

    Parameters
    ----------
    size : int
        At most this many entries; the memo is emptied when full (sweeps
        touch a handful of distinct structures: this only bounds memory).
    """

    def __init__(self, size: int = 1024) -> None:
        self.size = size
        self._entries: dict[tuple, tuple[tuple[Any, ...], V]] = {}
        self.hits = 0
        self.misses = 0

    def get(self, objects: tuple[Any, ...], extra: Hashable, make: Callable[[], V]) -> V:
        key = (tuple(id(o) for o in objects), extra)
        found = self._entries.get(key)
        if found is not None and all(a is b for a, b in zip(found[0], objects)):
            self.hits += 1
            return found[1]
        self.misses += 1
        value = make()
        if len(self._entries) >= self.size:
            self._entries.clear()
        self._entries[key] = (tuple(objects), value)
        return value

    def clear(self) -> None:
        self._entries.clear()
        self.hits = self.misses = 0

    def __len__(self) -> int:
        return len(self._entries)
