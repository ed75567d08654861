"""The labeler's key decoder: the escape sequences terminals send (xterm, VT100 application mode, rxvt/linux
console), read from a string and from a real pseudo-terminal in cbreak mode."""

from __future__ import annotations

import io
import os
import sys

import pytest

from nistbench.labeler.keys import decode, stream_keys, terminal_keys

# (bytes a terminal sends, the key names) - from xterm's ctlseqs ("PC-Style Function Keys") and the Linux
# console's keymap
SEQUENCES = [
    ("\x1b[C", ["right"]), ("\x1b[D", ["left"]), ("\x1b[A", ["up"]), ("\x1b[B", ["down"]),
    ("\x1bOC", ["right"]), ("\x1bOD", ["left"]),  # application cursor mode (DECCKM)
    ("\x1b[1;2C", ["shift-right"]), ("\x1b[1;2D", ["shift-left"]),
    ("\x1b[1;5C", ["ctrl-right"]), ("\x1b[1;3D", ["alt-left"]), ("\x1b[1;6C", ["shift-ctrl-right"]),
    ("\x1b[H", ["home"]), ("\x1b[F", ["end"]), ("\x1bOH", ["home"]), ("\x1bOF", ["end"]),
    ("\x1b[1~", ["home"]), ("\x1b[4~", ["end"]), ("\x1b[7~", ["home"]), ("\x1b[8~", ["end"]),  # linux, rxvt
    ("\x1b[5~", ["pageup"]), ("\x1b[6~", ["pagedown"]), ("\x1b[3~", ["delete"]), ("\x1b[3;2~", ["shift-delete"]),
    ("\x1b[15~", ["unknown:ESC [ 15~"]),  # F5: named unknown, never letters
    ("\x1b[<0;10;5M", ["unknown:ESC [ <0;10;5M"]),  # an SGR mouse report
    ("\x1bx", ["alt-x"]), ("\x1b\x1b", ["esc"]), ("\x1b", ["esc"]),
    ("2n\x1b[C\x1b[1;2Cq", ["2", "n", "right", "shift-right", "q"]),
    ("é→", ["é", "→"]), ("\r\x03", ["\r", "\x03"]),
]


@pytest.mark.parametrize("sent,names", SEQUENCES, ids=[repr(s) for s, _ in SEQUENCES])
def test_sequences_decode_to_key_names(sent, names):
    assert list(stream_keys(io.StringIO(sent))) == names


def test_a_lone_escape_is_not_glued_to_the_next_key():
    """After ESC the decoder asks whether a byte is waiting; when none is, ESC is a key of its own and the
    next key ('[' typed later) is read as itself."""
    chars = iter("\x1b[C")
    waiting = iter([False, True])  # asked once after the first ESC
    assert list(decode(lambda: next(chars, ""), lambda: next(waiting))) == ["esc", "[", "C"]


def test_a_sequence_cut_short_reads_no_further():
    assert list(stream_keys(io.StringIO("\x1b[1;2"))) == ["unknown:ESC [ 1;2"]
    assert list(stream_keys(io.StringIO("\x1b[1\x01x"))) == ["unknown:ESC [ 1", "x"]  # a control byte ends it


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="pseudo-terminals as on the labeler's Linux")
@pytest.mark.timeout(60)
def test_a_real_terminal_in_cbreak_mode():
    """Bytes written to a pseudo-terminal's master, one write per key as a terminal sends them, come out as
    key names from its slave side once the decoder has put it in cbreak mode; the mode is restored after."""
    import termios
    import threading
    import time

    master, slave = os.openpty()
    written = ["\x1b[1;2C", "3", "\x1b[D", "\x1b[H", "\x1bOF", "x", "\x1b"]  # the last: a lone Escape
    with os.fdopen(slave, "r", closefd=True) as tty_in:
        before = termios.tcgetattr(slave)

        def type_keys():  # a person typing, once the terminal is in cbreak mode (canonical mode holds lines)
            deadline = time.monotonic() + 30
            while termios.tcgetattr(slave)[3] & termios.ICANON and time.monotonic() < deadline:
                time.sleep(0.01)
            for data in written:
                os.write(master, data.encode())

        typist = threading.Thread(target=type_keys, daemon=True)
        typist.start()
        keys = terminal_keys(tty_in)
        got = [next(keys) for _ in written]
        keys.close()
        typist.join(30)
        assert got == ["shift-right", "3", "left", "home", "end", "x", "esc"]
        assert termios.tcgetattr(slave) == before
    os.close(master)
