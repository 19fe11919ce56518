"""The `pbsc` command's conventions: every option's default in its help, `--version`, argument
errors on stderr with exit status 2, and `pbsc demo` printing the addresses it bound."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import socket
import subprocess
import sys
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest

from app import __version__
from app.cli import SUBCOMMANDS, HelpFormatter, main
from app.live.demo import DB_NAME
from app.tools.harness import DemoNotStarted, free_port, printed_demo

ROOT = Path(__file__).resolve().parents[1]

ALL_CPUS = ",".join(map(str, sorted(os.sched_getaffinity(0))))
"""Every CPU this process may run on: as --loop-cpus, none left for the servers."""


def _parser(name: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=f"pbsc {name}", formatter_class=HelpFormatter)
    importlib.import_module(SUBCOMMANDS[name][0]).add_arguments(parser)
    return parser


@pytest.mark.parametrize("name", sorted(SUBCOMMANDS))
def test_every_option_help_shows_its_default(name):
    parser = _parser(name)
    formatter = parser._get_formatter()
    options = [a for a in parser._actions if a.option_strings and a.dest != "help"]
    for action in options:
        if action.required:
            continue
        text = formatter._expand_help(action)
        assert "default" in text, f"pbsc {name} {action.option_strings[0]}: {text!r}"


def test_the_demo_help_names_its_ports_and_host(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["demo", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for shown in ("(default: 127.0.0.1)", "(default: 8080)", "(default: 8000)", "(default 4;"):
        assert shown in out


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.strip() == f"pbsc {__version__}"


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (["--api-port", "0"], "--api-port = 0 is out of range [1, 65535]"),
        (["--viser-port", "70000"], "--viser-port = 70000 is out of range [1, 65535]"),
        (["--max-sessions", "0"], "--max-sessions = 0 is out of range [1, 64]"),
        (["--token", " "], "--token is empty"),
        (["--sessions-per-loop", "5"], "--sessions-per-loop = 5 is out of range [1, 4]"),
        (
            ["--max-sessions", "2", "--sessions-per-loop", "0"],
            "--sessions-per-loop = 0 is out of range",
        ),
        (["--model", "/no/such/model.xml"], "--model /no/such/model.xml"),
        (["--loop-cpus", "one"], "--loop-cpus 'one' is not a CPU list such as 1, 2,3 or 0-3"),
        (
            ["--loop-cpus", "4096"],
            "--loop-cpus '4096': CPU 4096 is not one this process may run on",
        ),
        (["--loop-cpus", ALL_CPUS], f"--loop-cpus '{ALL_CPUS}' leaves no CPU for the servers"),
        (["--data", __file__], f"--data {__file__} is not a folder"),  # not: run, not recording
        (["--viser-port", "9000"], "--viser-port is the 3-D view's port: --no-viewer has none"),
        (["--robot-ip", "192.0.2.1"], "--robot-ip is for --robot franka or franky-sim"),
        (["--franka-params", "x.json"], "--franka-params is for --robot franka or franky-sim"),
        (
            ["--robot", "franka", "--robot-ip", "192.0.2.1", "--max-sessions", "2"],
            "--max-sessions = 2: --robot franka is one arm",
        ),
    ],
)
def test_demo_argument_errors_go_to_stderr_with_exit_2(tmp_path, capsys, args, said):
    # a free --api-port: the refusals after the ports' check must not depend on 8000 being free
    port = str(free_port())
    assert main(["demo", "--no-viewer", "--data", str(tmp_path), "--api-port", port, *args]) == 2
    printed = capsys.readouterr()
    assert printed.out == "" and said in printed.err and printed.err.startswith("pbsc demo: ")


def test_an_argument_argparse_refuses_exits_2_on_stderr(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["demo", "--api-port", "eighty"])
    assert exit_.value.code == 2
    printed = capsys.readouterr()
    assert printed.out == "" and "--api-port: invalid int value: 'eighty'" in printed.err


def test_the_demo_prints_the_addresses_it_serves(tmp_path):
    viser, api = free_port(), free_port()
    command = [sys.executable, "-m", "app.cli", "demo", "--viser-port", str(viser),
               "--api-port", str(api), "--data", str(tmp_path)]  # fmt: skip
    with printed_demo(command) as (_, printed):
        assert printed.viser is not None and urlsplit(printed.viser).port == viser
        assert printed.api == f"http://127.0.0.1:{api}"
        assert httpx.get(printed.viser, timeout=10).status_code == 200
        assert httpx.get(f"{printed.api}/feedback", timeout=10).status_code == 200


def test_a_demo_that_never_says_it_serves_is_stopped_with_what_it_printed():
    command = [sys.executable, "-c", "import time; print('compiling', flush=True); time.sleep(60)"]
    with pytest.raises(DemoNotStarted, match=r"(?s)within 1.0 s \(a liveness bound\).*compiling"):
        with printed_demo(command, timeout=1.0):
            pass


@pytest.mark.parametrize("flag", ["--api-port", "--viser-port"])
def test_a_port_in_use_is_refused_naming_the_flag_that_moves_it(tmp_path, flag):
    """Checked before anything starts: one line and exit 2, not uvicorn's "[Errno 98]" and
    exit 1, nor Viser quietly on another port."""
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy = taken.getsockname()[1]
        command = [sys.executable, "-m", "app.cli", "demo", flag, str(busy), "--data",
                   str(tmp_path)]  # fmt: skip
        # --no-viewer for the API's port (no Viser started); a free one for Viser's
        command += ["--no-viewer"] if flag == "--api-port" else ["--api-port", str(free_port())]
        done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr == f"pbsc demo: port {busy} is in use ({flag} moves it)\n"
    assert not (tmp_path / DB_NAME).exists(), "nothing started"


def test_the_two_ports_of_the_demo_must_differ(tmp_path, capsys):
    port = str(free_port())
    assert main(["demo", "--viser-port", port, "--api-port", port, "--data", str(tmp_path)]) == 2
    assert capsys.readouterr().err == (
        f"pbsc demo: --viser-port and --api-port are both {port}: give two ports\n"
    )


@pytest.mark.parametrize(
    ("argv", "usage", "unknown"),
    [
        (["demo", "--vieser-port", "1"], "pbsc demo", "--vieser-port 1"),
        (["db", "backup", "copy.sqlite3", "--bogus"], "pbsc db backup", "--bogus"),
        (["study", "--out", "x", "--seeds", "2"], "pbsc study", "--seeds 2"),
        (["--bogus", "models"], "pbsc", "--bogus"),
    ],
)
def test_a_mistyped_option_shows_the_usage_of_its_subcommand(capsys, argv, usage, unknown):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"usage: {usage} [")
    assert err.endswith(f"\n{usage}: error: unrecognized arguments: {unknown}\n")


REQUIRED = {
    "demo": [], "study": ["--out", "o"], "replay": ["in.csv"], "bench": [], "soak": [],
    "export": ["--db", "d", "--out", "o"], "models": [], "sweep": ["g.json", "--out", "o"],
    "db backup": ["backup", "copy"], "db check": ["check", "d"],
}  # fmt: skip
"""Each subcommand's required arguments (values that are never read: the refusal comes first)."""


def _empty_values(command: str) -> list[tuple[str, list[str], bool]]:
    """(option or argument, arguments giving it an empty value, whether it has choices) for
    every option and argument of `command` (a subcommand, or "db backup") that takes a value."""
    required = REQUIRED[command]
    name, _, action_name = command.partition(" ")
    parser = _parser(name)
    if action_name:
        (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        parser = sub.choices[action_name]
    cases = []
    for action in parser._actions:
        if action.nargs == 0:
            continue
        if action.option_strings:
            flag = action.option_strings[0]
            if flag in required:
                at = required.index(flag) + 1
                argv = [*required[:at], "", *required[at + 1 :]]
            else:
                argv = [*required, flag, ""]
        else:  # a positional: the first of `required` after the action's name
            flag = action.metavar or action.dest
            at = 1 if action_name else 0
            argv = [*required[:at], "", *required[at + 1 :]]
        cases.append((flag, [name, *argv], action.choices is not None))
    return cases


@pytest.mark.parametrize("command", sorted(REQUIRED))
def test_an_empty_value_of_any_option_is_refused_in_one_line(capsys, command):
    """`--dask ""` ran a sweep serially, `--db ""` a simulated study, `--out ""` wrote into the
    current folder: an empty value is never taken as unset, nor as a path. (One with choices is
    argparse's invalid choice.)"""
    cases = _empty_values(command)
    assert cases
    for flag, argv, choices in cases:
        if choices:
            with pytest.raises(SystemExit) as exit_:
                main(argv)
            assert exit_.value.code == 2
            assert "invalid choice: ''" in capsys.readouterr().err, argv
            continue
        assert main(argv) == 2, argv
        printed = capsys.readouterr()
        assert printed.out == "" and printed.err == f"pbsc {command}: {flag} is empty\n", argv


NO_DASK = """
import sys


class NoDask:
    \"\"\"dask and distributed made unimportable, as where neither is installed.\"\"\"

    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in ("dask", "distributed"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None


sys.meta_path.insert(0, NoDask())
from app.cli import main

sys.exit(main(sys.argv[1:]))
"""
"""`python -c NO_DASK ARGS...`: pbsc ARGS without Dask."""


@pytest.mark.parametrize("command", ["sweep", "study"])
def test_dask_without_dask_installed_names_the_extra(tmp_path, command):
    (tmp_path / "grid.json").write_text(json.dumps({"volunteers": 1}))
    first = [str(tmp_path / "grid.json")] if command == "sweep" else ["--volunteers", "1"]
    out = tmp_path / "out"
    done = subprocess.run(
        [sys.executable, "-c", NO_DASK, command, *first, "--out", str(out), "--dask",
         "tcp://127.0.0.1:8786"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    (line,) = done.stderr.splitlines()
    assert line.startswith(f"pbsc {command}: --dask needs Dask")
    assert line.endswith(
        "not installed (No module named 'distributed'): pip install \"pbsc[dask]\""
    )
    assert not out.exists()
