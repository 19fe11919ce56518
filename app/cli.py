"""The `pbsc` command: one subcommand per module, each bringing its own arguments.

Each module named in SUBCOMMANDS defines `add_arguments(parser)` and `run(args) -> int`.
"""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS = {
    "demo": ("app.demo", "start the live demo: Viser on :8080, feedback page and REST on :8000"),
    "study": ("app.study", "run the paper's user study with simulated volunteers, or report"),
    "replay": ("controller.replay", "run a mode of the law open-loop over a recorded CSV"),
    "bench": ("app.bench", "time the law, the interface, the plant and the full loop"),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="pbsc", description="Performance-based shared control on a simulated FR3."
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    modules = {}
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        module = importlib.import_module(module_name)
        sub = commands.add_parser(name, help=help_text, description=module.__doc__)
        module.add_arguments(sub)
        modules[name] = module
    args = parser.parse_args(argv)
    return modules[args.command].run(args)


if __name__ == "__main__":
    sys.exit(main())
