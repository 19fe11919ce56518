"""The project's one root exception.

Every error pbsc raises on purpose derives from `PbscError`, each also from the built-in class
its callers already catch (ValueError for bad input, KeyError for an unknown id, RuntimeError for
a failed resource), so `except PbscError` catches all of pbsc's refusals and nothing of Python's
own. It lives in controller/ because controller/ imports nothing of the project and every other
room imports controller/.
"""


class PbscError(Exception):
    """An error pbsc raised on purpose, with a message naming what was wrong."""
