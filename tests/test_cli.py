"""The `pbsc` command's conventions: every option's default in its help, `--version`, argument
errors on stderr with exit status 2, and `pbsc demo` printing the addresses it bound."""

from __future__ import annotations

import argparse
import importlib
import os
import socket
import sys
from urllib.parse import urlsplit

import httpx
import pytest

from app import __version__
from app.cli import SUBCOMMANDS, HelpFormatter, main
from app.tools.harness import free_port, printed_demo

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
    for shown in ("(default: 127.0.0.1)", "(default: 8080)", "(default: 8000)", "(default: 4)"):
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
        (["--loop-processes", "5"], "--loop-processes = 5 is out of range [1, 4]"),
        (["--max-sessions", "2", "--loop-processes", "0"], "--loop-processes = 0 is out of range"),
        (["--model", "/no/such/model.xml"], "--model /no/such/model.xml"),
        (["--loop-cpus", "one"], "--loop-cpus 'one' is not a CPU list such as 1, 2,3 or 0-3"),
        (
            ["--loop-cpus", "4096"],
            "--loop-cpus '4096': CPU 4096 is not one this process may run on",
        ),
        (["--loop-cpus", ALL_CPUS], f"--loop-cpus '{ALL_CPUS}' leaves no CPU for the servers"),
    ],
)
def test_demo_argument_errors_go_to_stderr_with_exit_2(tmp_path, capsys, args, said):
    assert main(["demo", "--no-viewer", "--data", str(tmp_path), *args]) == 2
    printed = capsys.readouterr()
    assert printed.out == "" and said in printed.err and printed.err.startswith("pbsc demo: ")


def test_an_argument_argparse_refuses_exits_2_on_stderr(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["demo", "--api-port", "eighty"])
    assert exit_.value.code == 2
    printed = capsys.readouterr()
    assert printed.out == "" and "--api-port: invalid int value: 'eighty'" in printed.err


def test_the_demo_prints_the_viser_port_it_bound_when_the_asked_one_is_taken(tmp_path):
    """Viser moves to the next free port when the one asked for is taken: the printed address
    is the one it serves."""
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy = taken.getsockname()[1]
        api = free_port()
        command = [sys.executable, "-m", "app.cli", "demo", "--viser-port", str(busy),
                   "--api-port", str(api), "--data", str(tmp_path)]  # fmt: skip
        with printed_demo(command) as (_, printed):
            assert printed.viser is not None and printed.api == f"http://127.0.0.1:{api}"
            port = urlsplit(printed.viser).port
            assert port != busy
            assert httpx.get(printed.viser, timeout=10).status_code == 200
            assert httpx.get(f"{printed.api}/feedback", timeout=10).status_code == 200
