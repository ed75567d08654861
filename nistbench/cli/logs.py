"""Warnings on stderr: the ``nistbench`` loggers' one handler, each record one ``warning: message`` line like the
command line's ``error:`` lines. Imported when a command runs (``common.Handled.invoke``), not at start-up: rich's
logging and table modules are not needed for the help."""

from __future__ import annotations

import logging

from rich.console import Console
from rich.highlighter import NullHighlighter
from rich.logging import RichHandler
from rich.text import Text


class LineHandler(RichHandler):
    """Each record as one ``warning: message`` line, like the CLI's ``error:`` lines (no padded columns)."""

    def render(self, *, record, traceback, message_renderable):
        level = record.levelname.lower()
        return Text.assemble((f"{level}:", f"logging.level.{level}"), " ", message_renderable)


def log_to_stderr(console: Console) -> None:
    """The one handler of the ``nistbench`` loggers: warnings (and worse) rendered by rich on ``console``.
    Idempotent."""
    package = logging.getLogger("nistbench")
    if not any(isinstance(h, LineHandler) for h in package.handlers):
        package.addHandler(LineHandler(console=console, level=logging.WARNING, highlighter=NullHighlighter()))
