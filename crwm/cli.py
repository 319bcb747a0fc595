"""The `crwm` command line: each subcommand lives in its own module under `crwm.commands`."""

from __future__ import annotations

import argparse
import importlib
import sys

from rich.console import Console
from rich.markup import escape

from crwm import __version__
from crwm.errors import CRWMError

# Each module defines `register(subparsers)`, which adds a parser named after the module and sets
# `func(args) -> int`. Only the module of the command being run is imported, so that `crwm components`
# does not pay for torch.
COMMANDS = (
    "crwm.commands.collect",
    "crwm.commands.components",
    "crwm.commands.graph",
    "crwm.commands.validate",
    "crwm.commands.distill",
    "crwm.commands.auc",
    "crwm.commands.trajectories",
    "crwm.commands.demo",
)


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="crwm", description="Causal Reward World Models: zero-shot reward design with a causal graph."
    )
    parser.add_argument("--version", action="version", version=f"crwm {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    args = sys.argv[1:] if argv is None else argv
    chosen = [m for m in COMMANDS if m.rsplit(".", 1)[1] in args[:1]]
    for name in chosen or COMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser(argv).parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CRWMError as e:
        Console(stderr=True, soft_wrap=True).print(f"[bold red]error:[/] {escape(str(e))}", highlight=False)
        return 2
    except KeyboardInterrupt:
        Console(stderr=True).print("interrupted")
        return 130


if __name__ == "__main__":
    sys.exit(main())
