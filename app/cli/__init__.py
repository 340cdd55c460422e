"""The ``pushlab`` command line.

The flags of every command are in :mod:`app.cli.parsers`; each command group runs in its own
module (``lab``: push-test, limits, envelope, sweep, tune; ``serve``; ``bench``; ``robot``:
virtual-robot), imported only when that command runs. A :class:`~controller.errors.PushlabError`
(a bad argument, an invalid configuration or gains file) prints one line and exits with code 2;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import importlib
import sys
import warnings

from app.cli.parsers import build_parser
from controller.errors import PushlabError

EXIT_USAGE = 2


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    module, function = args.handler.split(":")
    run = getattr(importlib.import_module(module), function)

    def show(message: Warning | str, category: type[Warning], *_: object, **__: object) -> None:
        print(f"pushlab {args.command}: warning: {message}", file=sys.stderr)

    with warnings.catch_warnings():  # restored on return (main also runs inside tests)
        warnings.showwarning = show  # one line a user can read, not the line of code that warned
        try:
            return int(run(args) or 0)
        except PushlabError as exc:
            print(f"pushlab {args.command}: error: {exc}", file=sys.stderr)
            return EXIT_USAGE


__all__ = ["EXIT_USAGE", "build_parser", "main"]
