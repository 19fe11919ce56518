"""REST and the feedback page, on FastAPI.

- app.py: the app, its pages and its one table of refusals;
- problems.py: the refusal body, the shared request bodies and path parameters, the handlers;
- sessions.py, trials.py, participants.py: the routes of each resource;
- feedback.py: the feedback display's WebSocket; guard.py: the access token.

May import: app/live/session_api.py and snapshot.py (never a session or the transport),
app/live/protocol/, app/recording/, app/loop/, controller/.
"""
