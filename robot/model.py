"""Which FR3 MJCF to load: the bundled one, the official menagerie one, or a user's file.

Every model handed out has the joints `fr3_joint1`..`fr3_joint7` and a site `ee` (the point where
the person's force acts and whose position is the controller's EE position). A model without
`ee` gets one added 0.10 m beyond its `attachment_site` along the flange's z axis; the edited
model is written to a cached XML so that MuJoCo and pinocchio load the very same file.
"""

import hashlib
import pathlib
import tempfile

import numpy as np

JOINT_NAMES: tuple[str, ...] = tuple(f"fr3_joint{i}" for i in range(1, 8))
"""The seven FR3 joint names, base to flange."""

HOME_Q: np.ndarray = np.array([0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853])
"""Home configuration (rad): gripper pointing down, flange at about (0.5545, 0, 0.6245) m."""
HOME_Q.flags.writeable = False

BUNDLED_PATH = pathlib.Path(__file__).parent / "models" / "fr3.xml"
EE_SITE = "ee"
FLANGE_SITE = "attachment_site"
EE_OFFSET = 0.10
"""Distance (m) of the added `ee` site beyond the flange along the tool axis."""

_MENAGERIE_NAME = "franka_fr3"
_CACHE_DIR = pathlib.Path(tempfile.gettempdir()) / "pbsc_models"


class ModelError(Exception):
    """A model cannot be found, parsed, or lacks what the robot needs."""


def resolve_model(choice: str = "bundled") -> pathlib.Path:
    """Return the path of a loadable FR3 MJCF with the FR3 joints and an `ee` site.

    Args:
        choice: `"bundled"` (the project's own model), `"menagerie"` (the official
            `franka_fr3` scene, only if the `mujoco-menagerie` package already has it on
            disk; never downloads), or a path to a compatible MJCF.

    Raises:
        ModelError: the file is missing, does not compile, lacks a joint, or (menagerie) is
            not cached locally.
    """
    if choice == "bundled":
        return BUNDLED_PATH
    path = _menagerie_scene() if choice == "menagerie" else pathlib.Path(choice).expanduser()
    if not path.is_file():
        raise ModelError(f"model file {path} does not exist")
    return _with_ee_site(path.resolve())


def _menagerie_scene() -> pathlib.Path:
    hint = (
        f"the menagerie model needs one online run of the mujoco-menagerie package to fetch "
        f"{_MENAGERIE_NAME!r} (e.g. `mujoco-menagerie prefetch {_MENAGERIE_NAME}`)"
    )
    try:
        import mujoco_menagerie as mm
    except ImportError as e:
        raise ModelError(f"mujoco-menagerie is not installed; {hint}") from e
    try:
        robot = mm.get(_MENAGERIE_NAME)
        cached = mm.Cache().is_cached(robot)
    except Exception as e:  # the package's own errors and API drift alike mean "unavailable"
        raise ModelError(f"cannot query mujoco-menagerie ({e}); {hint}") from e
    if not cached:
        raise ModelError(f"{_MENAGERIE_NAME!r} is not on disk; {hint}")
    return pathlib.Path(robot.xml(robot.default_scene))


def _with_ee_site(path: pathlib.Path) -> pathlib.Path:
    # Imported here so that the pinocchio side (kinematics, interface) can use this module's
    # names on a real robot without the simulator installed.
    import mujoco

    try:
        spec = mujoco.MjSpec.from_file(str(path))
        model = spec.compile()
    except Exception as e:
        raise ModelError(f"model file {path} does not compile: {e}") from e
    missing = [
        name
        for name in JOINT_NAMES
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name) < 0
        or model.jnt_type[model.joint(name).id] != mujoco.mjtJoint.mjJNT_HINGE
    ]
    if missing:
        raise ModelError(f"model file {path} lacks the hinge joint(s) {', '.join(missing)}")
    if spec.site(EE_SITE) is not None:
        return path
    flange = spec.site(FLANGE_SITE)
    if flange is None:
        raise ModelError(f"model file {path} has neither an {EE_SITE!r} nor a {FLANGE_SITE!r} site")
    # The site goes on the flange's body, offset along the flange's own z axis.
    offset = np.zeros(3)
    mujoco.mju_rotVecQuat(offset, np.array([0.0, 0.0, EE_OFFSET]), np.asarray(flange.quat))
    flange.parent.add_site(name=EE_SITE, pos=np.asarray(flange.pos) + offset, quat=flange.quat)
    # Asset paths must stay valid from the cache directory.
    base = path.parent
    spec.meshdir = str((base / spec.meshdir).resolve())
    spec.texturedir = str((base / spec.texturedir).resolve())
    xml = spec.to_xml()
    _CACHE_DIR.mkdir(parents=True, exist_ok=True)
    out = _CACHE_DIR / f"{path.stem}_{hashlib.sha256(xml.encode()).hexdigest()[:12]}.xml"
    if not out.is_file():
        out.write_text(xml)
    return out
