"""The `pbsc` command: one subcommand per module, each bringing its own arguments.

Each module named in SUBCOMMANDS defines `add_arguments(parser)` and `run(args) -> int`. Only
the chosen subcommand's module is imported, so `pbsc replay` does not load Viser or MuJoCo.
Every option's help ends with its default (`HelpFormatter`); argument errors go to stderr with
exit status 2, argparse's convention, which the subcommands follow for their own checks: an
unknown option is shown with the usage of the subcommand it was given to, and an empty value
(`--dask ""`, `--out ""`) is refused here for every option and argument of every subcommand, in
one line (`pbsc sweep: --dask is empty`), rather than taken as unset or as the current folder
(of an option with choices, argparse refuses it as no choice).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable
from typing import Any

from app import __version__

SUBCOMMANDS = {
    "demo": ("app.live.demo", "start the live demo: Viser on :8080, feedback and REST on :8000"),
    "study": ("app.study.command", "run the paper's study with simulated volunteers, or report"),
    "replay": ("controller.replay", "run a mode of the law open-loop over a recorded CSV"),
    "bench": ("app.tools.bench", "time the law, the interface, the plant and the full loop"),
    "soak": ("app.tools.soak", "run concurrent volunteer-driven sessions for minutes, check them"),
    "export": ("app.recording.export", "write recorded trials as Parquet (one file per trial)"),
    "db": ("app.recording.maintenance", "back up a database while it records, or check one"),
    "models": ("app.live.view.models", "show which FR3 model is drawn and which is simulated"),
    "sweep": ("app.study.sweep", "run the study over a grid of law constants and person traits"),
}


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """A subcommand's docstring as written, and every option's default after its help, unless
    the help already names it (argparse's ArgumentDefaultsHelpFormatter would repeat it)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if (
            not action.option_strings
            or action.required
            or action.default is argparse.SUPPRESS
            or "default" in text.lower()
        ):
            return text
        if action.nargs == 0 and action.default is False:  # a flag (store_true)
            return f"{text} (default: off)"
        return f"{text} (default: %(default)s)"


def _refusing_empty(parser: argparse.ArgumentParser, empty: list[str]) -> None:
    """Make every option and argument of `parser` and of its subcommands' parsers that takes a
    value note an empty (or blank) one in `empty`, as "PROG: --flag", instead of handing it to
    its type: `Path("")` is the current folder, and the commands test `if args.x:`."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                _refusing_empty(sub, empty)
        elif action.nargs != 0 and action.choices is None:  # "" is no choice: argparse says
            name = action.option_strings[0] if action.option_strings else action.metavar
            action.type = _noting_empty(action.type, f"{parser.prog}: {name or action.dest}", empty)


def _noting_empty(kind: Any, name: str, empty: list[str]) -> Callable[[str], Any]:
    convert: Callable[[str], Any] = kind if callable(kind) else str

    def checked(text: str) -> Any:
        if isinstance(text, str) and not text.strip():
            empty.append(name)
            return text
        return convert(text)

    # argparse names the type in its errors ("invalid int value: 'eighty'")
    checked.__name__ = getattr(kind, "__name__", "value")
    return checked


def _chosen_parser(parser: argparse.ArgumentParser, args: argparse.Namespace) -> Any:
    """The innermost subcommand's parser `args` were parsed by (`pbsc db backup`'s, say)."""
    while True:
        subcommands = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subcommands or getattr(args, subcommands[0].dest, None) is None:
            return parser
        parser = subcommands[0].choices[getattr(args, subcommands[0].dest)]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(
        prog="pbsc", description="Performance-based shared control on a simulated FR3."
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = next((arg for arg in argv if not arg.startswith("-")), None)
    module = None
    empty: list[str] = []
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        sub = commands.add_parser(name, help=help_text)
        if name == chosen:
            module = importlib.import_module(module_name)
            sub.description = module.__doc__
            sub.formatter_class = HelpFormatter
            module.add_arguments(sub)
            _refusing_empty(sub, empty)
    # parse_known_args: argparse reports what a subcommand did not recognise at the top level,
    # with the top level's usage; here it goes to the subcommand's own parser.
    args, unknown = parser.parse_known_args(argv)
    assert module is not None  # parse_known_args exits on a missing or unknown command
    if unknown:
        before = argv[: argv.index(chosen)] if chosen in argv else []
        told = parser if any(arg in before for arg in unknown) else _chosen_parser(parser, args)
        told.error(f"unrecognized arguments: {' '.join(unknown)}")
    if empty:
        print(f"{empty[0]} is empty", file=sys.stderr)
        return 2
    return module.run(args)


if __name__ == "__main__":
    sys.exit(main())
