"""What every command of the ``nistbench`` command line shares: the two consoles and the output helpers, the one
handler every command runs inside (:class:`Handled`, the root group; warnings go through ``logs``), the help
layout, the options several commands take, and :class:`Default`, an option's default that the library decides.

Both consoles print text as it is (``markup=False``): paths, run ids, task names and error messages may hold
``[...]``, which rich markup would eat or fail on. Styled words are :class:`rich.text.Text` parts (:func:`styled`).
"""

from __future__ import annotations

import re
import sys
import textwrap
from collections.abc import Callable
from contextvars import ContextVar

import typer
from rich.console import Console
from rich.text import Text
from typer.core import TyperCommand, TyperGroup

from nistbench.errors import NistbenchError

_WIDTH = None if sys.stdout.isatty() else 140  # rich would wrap piped output at 80 columns
out = Console(width=_WIDTH, markup=False)
err = Console(stderr=True, width=None if sys.stderr.isatty() else 160, markup=False)
_kept: ContextVar[str | None] = ContextVar("nistbench_kept_on_interrupt", default=None)


def styled(*parts: str | tuple[str, str]) -> Text:
    """A line of plain strings and (text, style) parts; nothing in it is read as markup."""
    return Text.assemble(*parts)


def error(prefix: str, message: str) -> None:
    """One ``prefix message`` line on stderr, the prefix in bold red (``error:``, ``regression:``)."""
    err.print(styled((prefix, "bold red"), " ", message), highlight=False, soft_wrap=True)


def say(message) -> None:
    """The ``log``/``say`` callback handed to library functions: each message as one plain line."""
    out.print(str(message))


def fail(exc: NistbenchError) -> None:
    error("error:", str(exc))
    raise typer.Exit(2)


def on_interrupt(kept: str) -> None:
    """What the running command has kept if Ctrl-C stops it now (printed after ``interrupted:``)."""
    _kept.set(kept)


def names(text: str | None) -> tuple[str, ...]:
    """A comma-separated option (``pred, state``) as its names, stripped; empty for none."""
    return tuple(n.strip() for n in text.split(",") if n.strip()) if text else ()


class Default:
    """An option's default that the library decides (``Default(read)``: ``read()`` returns it), read when it is
    needed: a command's help shows it (``[default: ...]``), a run without the option gets it. So the command line
    names no policy of its own, and its start-up imports no library module (an instance is not a function: click
    calls it for the value, and typer's help shows ``str`` of it rather than ``(dynamic)``)."""

    def __init__(self, read: Callable[[], object]):
        self._read = read

    def __call__(self):
        return self._read()

    def __str__(self) -> str:
        return str(self._read())

    def __repr__(self) -> str:
        return f"Default({self._read.__name__})"


def _default_backbone() -> str:
    from nistbench.estimation.defaults import DEFAULT_BACKBONE

    return DEFAULT_BACKBONE


def _benchmark_backbone() -> str:
    from nistbench.estimation.defaults import BENCHMARK_BACKBONE

    return BENCHMARK_BACKBONE


DEFAULT_BACKBONE = Default(_default_backbone)  # fit's, online's, backbone info's
BENCHMARK_BACKBONE = Default(_benchmark_backbone)  # the published benchmark's: eval's, efficiency's

EXECUTOR = typer.Option("--executor", help="Where the work runs: local (this machine's processes) or ray (a "
                                           "Ray cluster; see docs/scale-out.md).")
RAY_ADDRESS = typer.Option("--ray-address", help="With --executor ray: auto or HOST:PORT of a running cluster "
                                                 "(default: start a local Ray with --jobs CPUs).")
PUBLISH = typer.Option("--publish", show_default=False,
                       help="Write the published reference under benchmarks/results/ instead of results/.")
ROOT = typer.Option("--root", help="Folder holding label sets as ROOT/<dataset>/<annotator>/.")


_NBSP = "\u00a0"


class _HelpFormatter(typer.Context.formatter_class):
    """Click's help layout, wrapped so that no word is split at a hyphen (``--no-overwrite``, ``nist-sim-v1``,
    paths) and a ``[default: ...]``, ``[required]`` or range note stays whole on one line."""

    def write_dl(self, rows, col_max: int = 30, col_spacing: int = 2) -> None:
        rows = list(rows)
        first_col = min(max((len(r[0]) for r in rows), default=0), col_max) + col_spacing
        for first, second in rows:
            self.write(f"{'':>{self.current_indent}}{first}")
            if not second:
                self.write("\n")
                continue
            if len(first) <= first_col - col_spacing:
                self.write(" " * (first_col - len(first)))
            else:
                self.write("\n" + " " * (first_col + self.current_indent))
            kept = re.sub(r"\[[^\]]*\]", lambda m: m.group(0).replace(" ", _NBSP), second)
            wrapper = textwrap.TextWrapper(max(self.width - first_col - 2, 10), break_on_hyphens=False,
                                           break_long_words=False)
            lines = [line.replace(_NBSP, " ") for line in wrapper.wrap(kept)] or [""]
            self.write(lines[0] + "\n")
            for line in lines[1:]:
                self.write(f"{'':>{first_col + self.current_indent}}{line}\n")


class _Context(typer.Context):
    formatter_class = _HelpFormatter


class Command(TyperCommand):
    context_class = _Context


class Group(TyperGroup):
    context_class = _Context


class Handled(TyperGroup):
    """The root group: every command, nested ones too, runs inside its ``invoke``, so none can miss the handling:
    a :class:`NistbenchError` is one ``error:`` line and exit 2, Ctrl-C one ``interrupted`` line (with what the
    command kept: :func:`on_interrupt`) and exit 130; anything else keeps its traceback."""

    context_class = _Context

    def invoke(self, ctx):
        from nistbench.cli.logs import log_to_stderr

        log_to_stderr(err)
        token = _kept.set(None)
        try:
            return super().invoke(ctx)
        except NistbenchError as exc:
            fail(exc)
        except KeyboardInterrupt:
            kept = _kept.get()
            err.print(f"interrupted: {kept}" if kept else "interrupted", highlight=False, soft_wrap=True)
            raise typer.Exit(130) from None
        finally:
            _kept.reset(token)


def typer_app(**settings) -> typer.Typer:
    """A module's commands (a Typer the root merges, unnamed) or a group of commands (``labels``, ``backbone``)."""
    return typer.Typer(rich_markup_mode=None, add_completion=False, **settings)
