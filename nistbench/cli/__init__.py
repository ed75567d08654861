"""The ``nistbench`` command line: :data:`app`, the root (``--version``), and the commands' groups, one module each.
Each command parses its options and calls one library function; the library decides (defaults, checks, which
engine or exporter runs), the command line presents.

Every command runs inside :meth:`~nistbench.cli.common.Handled.invoke`, the root group's: a
:class:`~nistbench.errors.NistbenchError` is one line on stderr and exit 2, Ctrl-C is one line (``interrupted``,
plus what the command kept) and exit 130, anything else is a bug and keeps its traceback. Warnings are ``logging``
records of the ``nistbench`` loggers, rendered on stderr (``common``: the consoles, the handler, the help layout).

Commands that write into a folder hold its lock (:mod:`nistbench.lock`) for the command's life: ``record`` its
dataset, ``eval`` and ``online`` their results folder (taken in the library calls they make), ``label`` its label
set (taken in ``labeler.app.label``).

Start-up stays light: the modules here import typer, rich and the light ``nistbench.errors``; everything else is
imported inside the command that needs it, and a default the library decides is read when it is needed
(``common.Default``).
"""

from __future__ import annotations

from typing import Annotated

import typer

from nistbench import __version__
from nistbench.cli import backbone, bench, dataset, label, online, record, results, transfer
from nistbench.cli.common import Handled, out

app = typer.Typer(cls=Handled, help="Symbolic state estimation for contact-rich robot insertion (NIST ATB1).",
                  no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  rich_markup_mode=None)


def _version(value: bool) -> None:
    if value:
        out.print(f"nistbench {__version__}")
        raise typer.Exit()


@app.callback()
def main(version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                               help="Print the version and exit.")] = False) -> None:
    """nistbench: record, label, estimate and benchmark symbolic states of insertion runs."""


# in the order `nistbench --help` lists them
for _module in (record, dataset, transfer, bench, online, results, label, backbone):
    app.add_typer(_module.commands)

__all__ = ["app"]
