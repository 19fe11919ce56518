"""Everything that runs: the 1 kHz station, live sessions, Viser and FastAPI, recording,
simulated volunteers and the study. Threads, sockets, files and clocks live here only.

Its rooms, each importing only the rooms below it (docs/architecture.md): cli.py and tools/;
live/ and study/ (which never import each other); recording/; loop/. May import controller/ and
robot/, which never import app/.
"""

__version__ = "0.1.0"
"""pbsc's version (pyproject.toml reads it from here; `pbsc --version` prints it)."""
