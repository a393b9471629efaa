"""Typed run events: what happened, when, and a line for people."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

__all__ = ["EventKind", "Event", "STOPPING_KINDS"]


class EventKind(str, Enum):
    """What an event records (the ``kind`` field of ``metrics.json`` events)."""

    START = "start"
    SWITCH = "switch"
    UNPROVEN = "unproven"  # gains run with --allow-unproven
    WARNING = "warning"
    DIVERGED = "diverged"
    INTERRUPTED = "interrupted"
    ERROR = "error"


# Kinds that end a run early.
STOPPING_KINDS = frozenset({EventKind.DIVERGED, EventKind.INTERRUPTED, EventKind.ERROR})


@dataclass(frozen=True)
class Event:
    """One event of a run.

    Attributes
    ----------
    t : float
        Simulated time [s].
    kind : EventKind
    text : str
        One line for the summary, the recording and ``metrics.json``.
    """

    t: float
    kind: EventKind
    text: str

    def to_json(self) -> dict:
        return {"t": float(self.t), "kind": self.kind.value, "text": self.text}
