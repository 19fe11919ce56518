"""The live app: threads, sockets and clocks. At this level, the sessions themselves: the session
API (session_api.py), one session and the manager of a server's sessions, the 1 kHz scheduler,
the published snapshot, the loop's statistics, the EE trail, the watchdog; `pbsc demo`
(demo.py) puts the rooms below together.

- transport/: the sessions in loop processes of their own (commands, the worker, the proxies);
- rest/: FastAPI (the app, problems and shared bodies, the routes, the feedback socket, the guard);
- view/: Viser (the server, the feedback panel and charts, the scene, the experimenter's panel);
- protocol/: the participants' blinded protocol (one participant's run, the registry).

May import: controller/, robot/, app/loop/, app/recording/; never app/study/ or app/tools/. Inside,
rest/ and view/ see sessions only through session_api.py (import-linter's contracts in
pyproject.toml say the layers).
"""
