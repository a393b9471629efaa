"""What the network views of a recording draw: loss rates per link, the worst links named, and the one-line account.

Pure numpy and text (no rerun): :mod:`consensus_mj.io.recording` logs what
these functions compute. Every message arrives exactly ``network.delay``
control periods late (docs/network.md), so a delay plot would be a straight
line: the account says it in words instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..sim.results import NetworkMetrics

__all__ = ["WORST_LINKS", "LossSeries", "loss_series", "network_account"]

# Links whose running loss rate is drawn (the most lossy ones); the team's rate is always drawn.
WORST_LINKS = 5


@dataclass(frozen=True)
class LossSeries:
    """The running loss rate of the team and of its worst links.

    Attributes
    ----------
    values : (T, 1 + k) the team's rate, then the k worst links' (lost / sent so far)
    labels : list of str, 1 + k
    links : list of int, k: the drawn links' indexes (most lossy first)
    """

    values: np.ndarray
    labels: list[str]
    links: list[int]


def loss_series(lost: np.ndarray, sent: np.ndarray, labels: Sequence[str], *, worst: int = WORST_LINKS) -> LossSeries:
    """Running loss rates from cumulative counts: ``lost, sent (T, L)`` per link at the stored samples."""
    total = lost.sum(axis=1) / np.maximum(sent.sum(axis=1), 1)
    final = lost[-1] / np.maximum(sent[-1], 1)
    order = [int(i) for i in np.argsort(-final, kind="stable")[: min(worst, lost.shape[1])]]
    rates = lost[:, order] / np.maximum(sent[:, order], 1)
    names = [f"all {lost.shape[1]} links: {final_rate:.2%} lost" for final_rate in [total[-1]]]
    names += [f"link {labels[i]}: {final[i]:.2%} lost" + (" (the most lossy)" if j == 0 else "")
              for j, i in enumerate(order)]
    return LossSeries(values=np.column_stack([total, rates]), labels=names, links=order)


def network_account(net: NetworkMetrics, *, worst: int = 3) -> str:
    """One line: messages lost of sent in total and on the worst links, and how late every delivered one was."""
    parts = []
    if net.messages_sent:
        rate = net.messages_lost / net.messages_sent
        parts.append(f"{net.messages_lost} of {net.messages_sent} messages lost ({rate:.2%}; loss {net.loss_rate:g} "
                     "configured)")
        lossy = sorted((link for link in net.per_link if link.sent), key=lambda link: -link.lost / link.sent)[:worst]
        if net.loss_rate > 0 and lossy:
            parts.append("most lossy links " + ", ".join(f"{link.link} {link.lost / link.sent:.2%}" for link in lossy))
    if net.delay_steps:
        parts.append(f"every delivered message {net.delay_steps} control period(s) ({net.delay_s:g} s) late")
    if net.position_noise:
        parts.append(f"position noise {net.position_noise:g} m")
    return "network: " + "; ".join(parts) if parts else "network: no impairment"
