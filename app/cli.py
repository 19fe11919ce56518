"""The `pbsc` command: one subcommand per module, each bringing its own arguments.

Each module named in SUBCOMMANDS defines `add_arguments(parser)` and `run(args) -> int`. Only
the chosen subcommand's module is imported, so `pbsc replay` does not load Viser or MuJoCo.
Every option's help ends with its default (`HelpFormatter`); argument errors go to stderr with
exit status 2, argparse's convention, which the subcommands follow for their own checks.
"""

from __future__ import annotations

import argparse
import importlib
import sys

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
        return f"{text} (default: %(default)s)"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(
        prog="pbsc", description="Performance-based shared control on a simulated FR3."
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = next((arg for arg in argv if not arg.startswith("-")), None)
    module = None
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        sub = commands.add_parser(name, help=help_text)
        if name == chosen:
            module = importlib.import_module(module_name)
            sub.description = module.__doc__
            sub.formatter_class = HelpFormatter
            module.add_arguments(sub)
    args = parser.parse_args(argv)
    assert module is not None  # parse_args exits on a missing or unknown command
    return module.run(args)


if __name__ == "__main__":
    sys.exit(main())
