"""The participants' blinded protocol: six trials in a counterbalanced order, the modes shown as
letters, the questionnaire.

- run.py: one participant's run on one live session;
- registry.py: the participants of a server and the run on each session.

May import: app/live/session_api.py, app/recording/ (the participants' store), app/loop/
(the conditions), controller/. Used by rest/ and view/.
"""
