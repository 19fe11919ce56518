"""The Viser view: one session, scene and GUI per browser tab.

- viewer.py: the server and each tab's GUI; scene.py: the tab's 3-D scene;
- panel.py: the feedback panel and the live charts;
- experimenter.py: the experimenter's study panel; models.py: `pbsc models`.

May import: app/live/session_api.py and snapshot.py (never a session or the transport),
app/live/protocol/, app/loop/, robot/, controller/.
"""
