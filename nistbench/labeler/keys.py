"""Key presses from a terminal: bytes in, key names out.

A terminal in cbreak mode sends a printable key as its character and a special key as an escape sequence:
``ESC [ C`` for →, ``ESC [ 1 ; 2 C`` for Shift+→, ``ESC [ H`` or ``ESC [ 1 ~`` for Home, ``ESC O F`` for End in
application mode, and so on (ECMA-48 CSI and SS3 sequences). :func:`decode` turns a stream of characters into
key names:

* a printable key or control character: itself (``"a"``, ``"3"``, ``"\\r"``, ``"\\x03"``);
* ``"left"``, ``"right"``, ``"up"``, ``"down"``, ``"home"``, ``"end"``, ``"pageup"``, ``"pagedown"``,
  ``"delete"``, ``"insert"``, with a ``"shift-"``, ``"alt-"`` or ``"ctrl-"`` prefix (in that order, joined) when
  the sequence carries a modifier (xterm's ``;2`` .. ``;8``);
* ``"esc"`` for a lone Escape (no byte follows it within the terminal's grace period, or the stream ends);
* ``"unknown:<sequence>"`` for a well-formed sequence it has no name for (F-keys, mouse reports), so a
  stray sequence never turns into letters.

The decoder reads nothing beyond the key it returns: after ``ESC`` it asks ``more()`` whether a byte is waiting
before it reads one (a terminal sends a sequence in one write; a person pressing Escape sends one byte).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

ESC = "\x1b"
ESC_GRACE_S = 0.05  # how long a lone ESC waits for the rest of a sequence (vim's default ttimeoutlen is 100 ms)

_FINAL = {"A": "up", "B": "down", "C": "right", "D": "left", "H": "home", "F": "end"}
_TILDE = {"1": "home", "2": "insert", "3": "delete", "4": "end", "5": "pageup", "6": "pagedown", "7": "home",
          "8": "end"}


def _modifiers(code: str) -> str:
    """xterm's modifier parameter (1 + shift + 2 alt + 4 ctrl) as a name prefix: "2" -> "shift-"."""
    try:
        bits = int(code) - 1
    except ValueError:
        return ""
    return "".join(name for bit, name in ((1, "shift-"), (2, "alt-"), (4, "ctrl-")) if bits & bit)


def _name_csi(params: str, final: str) -> str | None:
    parts = params.split(";") if params else []
    if final in _FINAL:
        mod = _modifiers(parts[1]) if len(parts) > 1 else ""
        return mod + _FINAL[final]
    if final == "~" and parts and parts[0] in _TILDE:
        mod = _modifiers(parts[1]) if len(parts) > 1 else ""
        return mod + _TILDE[parts[0]]
    return None


def decode(read: Callable[[], str], more: Callable[[], bool] = lambda: True) -> Iterator[str]:
    """Key names (see the module docstring) from ``read()``, which returns one character or ``""`` at the end;
    ``more()`` says whether a character is waiting (asked only after ``ESC``)."""
    while ch := read():
        if ch != ESC:
            yield ch
            continue
        if not more():
            yield "esc"
            continue
        nxt = read()
        if nxt == "":
            yield "esc"
            return
        if nxt == "O":  # SS3: ESC O <final> (application cursor keys)
            final = read() if more() else ""
            yield _FINAL.get(final, f"unknown:ESC O {final}") if final else "alt-O"
            continue
        if nxt != "[":
            yield "esc" if nxt == ESC else f"alt-{nxt}"  # ESC then a key: Alt+key in most terminals
            continue
        params, final = "", ""
        while c := read():  # CSI: parameter and intermediate bytes 0x20-0x3F, then a final byte 0x40-0x7E
            if "\x40" <= c <= "\x7e":
                final = c
                break
            if not "\x20" <= c <= "\x3f" or len(params) > 32:
                break
            params += c
        if not final:
            yield f"unknown:ESC [ {params}"
            if not c:
                return
            continue
        yield _name_csi(params, final) or f"unknown:ESC [ {params}{final}"


def stream_keys(stream) -> Iterator[str]:
    """Key names from a text stream that is not a terminal (a pipe, a file, a test's ``io.StringIO``):
    everything is already there, so an ``ESC`` followed by more characters starts a sequence."""
    return decode(lambda: stream.read(1))


@contextmanager
def terminal(stream=None, *, grace_s: float = ESC_GRACE_S) -> Iterator[Iterator[str]]:
    """Key names typed on the terminal ``stream`` (default stdin), in cbreak mode (keys arrive one by one,
    unechoed; Ctrl-C still interrupts) from entering the block to leaving it, when the terminal's settings
    are restored. Keys typed before the first is read (while a run opens) are kept. A stream that is not a
    terminal is read as :func:`stream_keys` does."""
    stream = stream or sys.stdin
    if not stream.isatty():
        yield stream_keys(stream)
        return
    import codecs
    import select
    import termios
    import tty

    fd = stream.fileno()
    old = termios.tcgetattr(fd)
    utf8 = codecs.getincrementaldecoder("utf-8")(errors="replace")
    pending: list[str] = []

    def read() -> str:
        while not pending:
            data = os.read(fd, 64)
            if not data:
                return ""
            pending.extend(utf8.decode(data))
        return pending.pop(0)

    def more() -> bool:
        return bool(pending) or bool(select.select([fd], [], [], grace_s)[0])

    tty.setcbreak(fd)
    try:
        yield decode(read, more)
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)


def terminal_keys(stream=None, *, grace_s: float = ESC_GRACE_S) -> Iterator[str]:
    """:func:`terminal` as one iterator: cbreak mode from the first key read until the iterator ends or is
    closed."""
    with terminal(stream, grace_s=grace_s) as keys:
        yield from keys
