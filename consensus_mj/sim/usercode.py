"""A user's controller as the loop runs it: guarded, given copies, and held to the map it declares.

A ``"python"`` law (``controller.object``) is never handed to the loop
itself. :func:`user_controller` wraps it in a :class:`GuardedController`,
which

- calls every method and property of the user's object through
  :func:`~consensus_mj.core.usercode.call_user` (an exception or
  ``sys.exit`` is one :class:`~consensus_mj.core.errors.UserCodeError`
  naming ``controller.object``, the call and the sample);
- gives it read-only copies of the positions (a law writing ``y += ...``
  moves nothing of the plant's, and raises);
- checks what it returns: an array of its ``output_shape``, ``v``, ``u``,
  ``d_hat`` of shape ``(B, n, A)`` and finite, and ``.u`` (what the loop
  applies) equal to the ``u`` of the block it returned (what is recorded);
- for a law that declares ``linear_map``, runs the built-in controller of
  the declared map beside it at every sample and ends the run when ``v``,
  ``u``, ``.u`` or ``d_hat`` differ (to 1e-9 of the outputs' scale): the
  certificate is about the declared map, so the map must be what runs, in
  every mode, at every sample;
- polls ``should_stop`` before each call (a signal is acted on within one
  call of the user's code).

:func:`check_user_law` runs the same guard before any work (the proof
stage, where a signal raises at once) on random positions, over every
topology mode the schedule uses and then switching between them: a law
that fails or lies there is refused in one line, exit 2, nothing written.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import numpy as np

from ..control.compiled import DENSE_MAX_AGENTS, DenseController, StructuredController
from ..control.protocol import OUTPUT_NAMES, Controller
from ..core.errors import Interrupted, UserCodeError
from ..core.usercode import call_user, one_line
from ..model.closedloop import CompiledLoop
from ..model.reference import Reference

__all__ = ["GuardedController", "user_controller", "check_user_law", "check_samples", "frozen_copy", "MAP_TOLERANCE",
           "CHECK_SAMPLES_PER_MODE"]

MAP_TOLERANCE = 1e-9  # of the larger of 1 and the outputs' magnitude: what "executes the declared map" allows
CHECK_SAMPLES_PER_MODE = 64  # samples of each used mode in the start check (then as many switching between them)


def frozen_copy(a: np.ndarray) -> np.ndarray:
    """A read-only copy of ``a`` whose memory is an immutable bytes object (it cannot be made writable again)."""
    a = np.ascontiguousarray(a, dtype=float)
    return np.frombuffer(a.tobytes(), dtype=float).reshape(a.shape)


def _describe(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape} and dtype {value.dtype}"
    return f"a {type(value).__name__}"


class GuardedController:
    """The :class:`~consensus_mj.control.protocol.Controller` the loop runs for a user's law (module docstring).

    Parameters
    ----------
    user : object
        What the user's factory returned.
    what : str
        ``"<file>: controller.object: module:factory"``: the start of every message.
    shape : (B, n, A)
        The batch shape the loop needs.
    reference : Controller, optional
        The built-in controller of the declared map (a law that declares one).
    mode_names : sequence of str
        The topology modes' names, for messages.
    h : float
        Control period [s], for messages.
    should_stop : callable, optional
        Polled before each call of the user's code; a signal name raises Interrupted.
    checking : bool
        The start check (random positions): messages say so instead of a time.

    The user's ``reset`` is called at the first :meth:`update` (inside the loop, so that its failure ends
    the run like any other).
    """

    def __init__(self, user: Any, *, what: str, shape: tuple[int, int, int], reference: Controller | None = None,
                 mode_names: Sequence[str] = (), h: float = 1.0,
                 should_stop: Callable[[], str | None] | None = None, checking: bool = False) -> None:
        self.checking = checking
        self.user, self.what, self.reference, self.mode_names, self.h = user, what, reference, tuple(mode_names), h
        self.should_stop = should_stop
        self._shape = tuple(int(s) for s in shape)
        got = self._call("batch_shape", lambda: user.batch_shape)
        if not isinstance(got, tuple) or tuple(got) != self._shape:
            raise UserCodeError(f"{what}: batch_shape is {one_line(repr(got), 80)}, expected {self._shape}")
        out = self._call("output_shape", lambda: user.output_shape)
        if not isinstance(out, tuple) or not all(isinstance(s, (int, np.integer)) and s >= 0 for s in out):
            raise UserCodeError(f"{what}: output_shape is {one_line(repr(out), 80)}, expected a tuple of sizes")
        self._user_output = tuple(int(s) for s in out)
        self._block = np.zeros((len(OUTPUT_NAMES),) + self._shape)
        self._y0: np.ndarray | None = None

    # ------------------------------------------------------------ protocol --

    @property
    def batch_shape(self) -> tuple[int, int, int]:
        return self._shape  # type: ignore[return-value]

    @property
    def output_shape(self) -> tuple[int, ...]:
        return self._block.shape

    @property
    def u(self) -> np.ndarray:
        return self._block[OUTPUT_NAMES.index("u")]

    def select(self, blocks: np.ndarray, name: str) -> np.ndarray:
        return blocks[..., OUTPUT_NAMES.index(name), :, :, :]

    def reset(self, y0: np.ndarray) -> None:
        self._y0 = frozen_copy(y0)
        if self.reference is not None:
            self.reference.reset(y0)

    def update(self, k: int, y: np.ndarray, mode: int) -> np.ndarray:
        if self._y0 is not None:
            y0, self._y0 = self._y0, None
            self._call("reset(y0)", lambda: self.user.reset(y0))
        at = f"update(k={k})"
        positions = frozen_copy(y)
        block = self._call(at, lambda: self.user.update(k, positions, mode))
        if not isinstance(block, np.ndarray) or block.shape != self._user_output:
            raise UserCodeError(f"{self.what}: {at} returned {_describe(block)}, expected an array of its "
                                f"output_shape {self._user_output}")
        for i, name in enumerate(OUTPUT_NAMES):
            self._block[i] = self._output(f"select(block, {name!r}) at sample {k}", partial(self._select, block, name))
        applied = self._output(f"u at sample {k}", lambda: self.user.u)
        if not _close(applied, self._block[1]):
            raise UserCodeError(f"{self.what}: .u differs from the u of the block update returned at sample {k} "
                                f"({self._when(k, mode)}): the loop applies .u and records the block's")
        if self.reference is not None:
            self._compare(k, mode, self.reference.update(k, y, mode))
        return self._block

    # ------------------------------------------------------------- helpers --

    def _select(self, block: np.ndarray, name: str) -> Any:
        return self.user.select(block, name)

    def _call(self, at: str, function: Callable[[], Any]) -> Any:
        """``function()`` (a call of the user's code) through the guard, after polling ``should_stop``."""
        stop = self.should_stop() if self.should_stop is not None else None
        if stop:
            raise Interrupted(stop)
        return call_user(f"{self.what}: {at}", function)

    def _output(self, at: str, function: Callable[[], Any]) -> np.ndarray:
        value = self._call(at, function)
        if not isinstance(value, np.ndarray) or value.shape != self._shape:
            raise UserCodeError(f"{self.what}: {at} is {_describe(value)}, expected an array of shape {self._shape}")
        if not np.isfinite(value).all():
            raise UserCodeError(f"{self.what}: {at} is not finite (inf or NaN)")
        return value

    def _when(self, k: int, mode: int) -> str:
        name = self.mode_names[mode] if 0 <= mode < len(self.mode_names) else str(mode)
        if self.checking:
            return f"topology mode {name!r}, in the start check on random positions"
        return f"t = {k * self.h:.6g} s, topology mode {name!r}"

    def _compare(self, k: int, mode: int, block: np.ndarray) -> None:
        assert self.reference is not None
        for i, name in enumerate(OUTPUT_NAMES):
            want = self.reference.select(block, name)
            if not _close(self._block[i], want):
                worst = float(np.max(np.abs(self._block[i] - want)))
                raise UserCodeError(
                    f"{self.what}: does not execute the linear map it declares: {name} differs at sample {k} "
                    f"({self._when(k, mode)}) by {worst:.3g}: its certificate would not be about the loop that runs")


def _close(got: np.ndarray, want: np.ndarray) -> bool:
    scale = max(1.0, float(np.max(np.abs(want)))) if want.size else 1.0
    return bool(np.max(np.abs(got - want), initial=0.0) <= MAP_TOLERANCE * scale)


def _builtin(loops: Sequence[CompiledLoop], references: Sequence[Reference]) -> Controller:
    """The built-in controller of the declared map (what the certificate is about)."""
    if loops[0].n_agents <= DENSE_MAX_AGENTS:
        return DenseController(loops, references)
    return StructuredController(loops, references)


def user_controller(loops: Sequence[CompiledLoop], references: Sequence[Reference], *, source: str, axes: int,
                    should_stop: Callable[[], str | None] | None = None, checking: bool = False) -> GuardedController:
    """The user's controller for ``loops`` (its factory called through the guard), wrapped for the loop.

    Raises
    ------
    UserCodeError
        The factory fails or returns something that is not a Controller.
    """
    spec = loops[0].spec
    what = f"{source}: controller.object: {spec.user_name}"
    made = call_user(f"{what}(loops, references)", spec.user, list(loops), list(references))
    if not call_user(f"{what}: its controller", isinstance, made, Controller):
        raise UserCodeError(f"{what} returned {_describe(made)}, which does not implement the Controller protocol")
    shape = (len(loops), loops[0].n_agents, axes)
    reference = _builtin(loops, references) if spec.declares_map else None
    return GuardedController(made, what=what, shape=shape, reference=reference,
                             mode_names=[g.name for g in loops[0].graphs], h=spec.h, should_stop=should_stop,
                             checking=checking)


def check_samples(modes: np.ndarray, *, per_mode: int = CHECK_SAMPLES_PER_MODE) -> list[int]:
    """The mode of each sample of the start check: every used mode in turn, then switching between them.

    At most ``len(modes)`` samples (the controllers hold the reference's samples of the run only).
    """
    used = list(dict.fromkeys(int(m) for m in modes))
    per = max(1, min(per_mode, len(modes) // (2 * len(used))))
    held = [m for m in used for _ in range(per)]
    switching = [used[i % len(used)] for i in range(per * len(used))]
    return (held + switching)[: len(modes)]


def check_user_law(loops: Sequence[CompiledLoop], references: Sequence[Reference], *, source: str, axes: int) -> None:
    """Run the user's controller through the guard on random positions over :func:`check_samples` (module docstring).

    Raises
    ------
    UserCodeError
        It fails, returns what the loop cannot use, or (declaring a map) departs from it.
    """
    controller = user_controller(loops, references, source=source, axes=axes, checking=True)
    sequence = check_samples(loops[0].modes)
    y = np.random.default_rng(0).normal(size=(len(sequence),) + tuple(controller.batch_shape))
    controller.reset(y[0])
    for k, mode in enumerate(sequence):
        controller.update(k, y[k], mode)
