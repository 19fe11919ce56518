"""Everything that runs: the 1 kHz station, live sessions, Viser and FastAPI, recording,
simulated volunteers and the study. Threads, sockets, files and clocks live here only."""
