"""The paper's performance-based shared-control law, pure numpy.

No MuJoCo, no pinocchio, no I/O, no threads: a researcher can feed it a real robot's logs
(see `controller.replay`). Blocks, named after the paper's:

- `admittance`: human command from force, eq. (2);
- `paths` and `follower`: the reactive path follower, Sec. 2.4;
- `performance`: the performance factors, eqs. (6)-(8);
- `law`: robot command (3), shared velocity command (4)-(5), and the three modes;
- `metrics`: the study's metrics of a trial, Sec. 3.2.

Imports nothing of the project (robot/ and app/ import it): numpy only.
"""

from controller.law import Command, Law, make_law
from controller.params import LawParams, ParameterError
from controller.paths import Circle, Path, Polyline, path_from_dict

__all__ = [
    "Circle",
    "Command",
    "Law",
    "LawParams",
    "ParameterError",
    "Path",
    "Polyline",
    "make_law",
    "path_from_dict",
]
