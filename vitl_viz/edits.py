"""Number boxes and slider boxes that apply the number a person finished typing, never a prefix.

What viser gives (1.1): a number box (``add_number``) sends the *parsed* value of every
keystroke, and a value equal to the last one sends nothing, so typing ``0.002`` sends
``0`` and then, three keys later, ``0.002``: the server cannot tell a pause at ``0``
from typing ``0.00``.  A text box (``add_text``) sends the raw text of every keystroke
(``"0"``, ``"0."``, ``"0.0"``, ...), and a form (``add_form``) sends a submit when Enter
is pressed in any of its inputs.  A slider's own box sends parsed values like a number box.

So the settings typed as numbers are text boxes inside a form, and each edit applies

* at once when the person presses Enter (the form's submit), or runs, steps or resets
  (the app calls :meth:`Edits.finish`): a text that is not a number is then refused with
  a sentence, once, and the box goes back to the value in use;
* after ``pause_s`` without a keystroke, only when the text is a *complete* number
  (:data:`NUMBER`: ``0.`` ``1e`` ``-`` are not, ``0.5`` and ``1e-5`` are).

A value the worker refuses (out of range) is said once by the worker; the box then
shows the value in use again.  Meanwhile the painter leaves a box that is being edited
alone (:meth:`Edits.show`).
"""

from __future__ import annotations

import contextlib
import math
import re
import threading
from dataclasses import dataclass
from typing import Any, Callable

# A finished decimal number: digits with an optional fraction, or a fraction alone, and an
# optional complete exponent.  Prefixes such as "0.", "1e", "1e-" and "-" do not match.
NUMBER = re.compile(r"[+-]?(\d+(\.\d+)?|\.\d+)([eE][+-]?\d+)?")


def parse(text: Any, integer: bool = False) -> float | int | None:
    """The number a box shows, or None when it is not a finished number (or not whole for ``integer``)."""
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        v = float(text)
    elif isinstance(text, str) and NUMBER.fullmatch(text.strip()):
        v = float(text.strip())
    else:
        return None
    if not math.isfinite(v):
        return None
    if integer:
        return int(v) if v == round(v) else None
    return v


def number_text(value: float | int, integer: bool = False) -> str:
    """How a box shows a value in use: whole numbers without a point, floats at full precision."""
    return str(int(value)) if integer else repr(float(value))


class Guard:
    """Marks the calling thread as the program setting GUI values (callbacks then ignore them)."""

    def __init__(self):
        self._local = threading.local()

    @property
    def active(self) -> bool:
        return getattr(self._local, "on", False)

    @contextlib.contextmanager
    def __call__(self):
        old = self.active
        self._local.on = True
        try:
            yield
        finally:
            self._local.on = old


@dataclass
class _Box:
    handle: Any
    label: str
    integer: bool
    apply: Callable[[Any], None]
    settled: Any  # what the box last showed that is dealt with (written by us, or applied)
    timer: threading.Timer | None = None

    @property
    def is_text(self) -> bool:
        return isinstance(self.handle.value, str)


class Edits:
    """The boxes whose edits apply when finished; ``apply(value)`` of each is called with the finished number.

    ``ack(text)`` acknowledges a keystroke at once, ``refuse(label, text)`` says why a text is
    not a number, ``done()`` is called after an edit was dealt with (the page redraws).
    """

    def __init__(self, guard: Guard, ack: Callable[[str], None], refuse: Callable[[str, str], None],
                 done: Callable[[], None], pause_s: float):
        self.guard, self._ack, self._refuse, self._done, self.pause_s = guard, ack, refuse, done, pause_s
        self._boxes: dict[str, _Box] = {}
        self._lock = threading.RLock()

    def add(self, key: str, handle: Any, label: str, apply: Callable[[Any], None], integer: bool = False) -> None:
        self._boxes[key] = _Box(handle, label, integer, apply, handle.value)
        handle.on_update(lambda _: self._changed(key))

    def _changed(self, key: str) -> None:
        """A keystroke (or a slider's move): acknowledge now; a complete number applies after the pause."""
        if self.guard.active:
            return
        box = self._boxes[key]
        with self._lock:
            _stop(box)
            text = box.handle.value
            if parse(text, box.integer) is None:
                self._ack(f"{box.label}: {text!r} is not a number yet (finish it, or press Enter)")
                return
            self._ack(f"{box.label} = {text} (applying when you stop typing)")
            t = threading.Timer(self.pause_s, self._paused, args=(key,))
            t.daemon = True
            box.timer = t
            t.start()

    def _paused(self, key: str) -> None:
        box = self._boxes[key]
        try:
            with self._lock:
                if box.timer is not threading.current_thread():
                    return  # a later keystroke or finish() took over
                self._apply(box)
                box.timer = None
        finally:
            self._done()

    def finish(self) -> None:
        """Apply every edit now (Enter, or a run about to use them): a text that is not a number is refused."""
        with self._lock:
            for box in self._boxes.values():
                if box.timer is not None or box.handle.value != box.settled:
                    _stop(box)
                    self._apply(box)
        self._done()

    def discard(self) -> None:
        """Drop the edits (the settings are about to be replaced): the boxes show the values in use again."""
        with self._lock:
            for box in self._boxes.values():
                _stop(box)
                box.settled = box.handle.value

    def _apply(self, box: _Box) -> None:
        text = box.handle.value
        box.settled = text
        v = parse(text, box.integer)
        if v is None:
            self._refuse(box.label, text)
        else:
            box.apply(v)

    def show(self, key: str, value: float | int, force: bool = False) -> None:
        """Put the value in use into the box, unless a person is editing it (``force``: always)."""
        box = self._boxes[key]
        with self._lock:
            editing = box.timer is not None or box.handle.value != box.settled
            if (editing and not force) or parse(box.handle.value, box.integer) == value and box.handle.value == box.settled:
                return
            _stop(box)
            with self.guard():
                box.handle.value = number_text(value, box.integer) if box.is_text else value
            box.settled = box.handle.value

    def pending(self) -> bool:
        """An edit waits for its pause."""
        return any(b.timer is not None for b in self._boxes.values())

    def close(self) -> None:
        with self._lock:
            for box in self._boxes.values():
                _stop(box)


def _stop(box: _Box) -> None:
    """The box's pause ends without applying anything."""
    if box.timer is not None:
        box.timer.cancel()
        box.timer = None
