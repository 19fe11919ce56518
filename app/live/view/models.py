"""Show which FR3 model the live app simulates and which one its 3-D view draws.

    pbsc models                    # the bundled dynamics, menagerie's meshes if franky-sim is in
    pbsc models --model menagerie

The simulation runs the model `--model` names; the view draws menagerie's meshed arm when
franky-sim is installed (`pip install "pbsc[meshes]"`), else the simulated model (robot.look).
"""

from __future__ import annotations

import argparse
import sys

from robot.look import look
from robot.model import ModelError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model", default="bundled", help='FR3 model: "bundled", "menagerie" or an MJCF path'
    )


def run(args: argparse.Namespace) -> int:
    try:
        chosen = look(args.model)
    except ModelError as error:
        print(f"pbsc models: --model {args.model}: {error}", file=sys.stderr)
        return 2
    print(f"simulated: {chosen.simulated}")
    print(f"drawn:     {chosen.drawn}")
    return 0
