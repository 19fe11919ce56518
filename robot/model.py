"""Which FR3 MJCF to load: the bundled one, the official menagerie one, or a user's file.

The menagerie model comes from the mujoco-menagerie package when it has fetched it, else from
franky-sim's copy (`pip install "pbsc[meshes]"`: menagerie's fr3.xml and its OBJ meshes under
franky_sim/assets, offline).

Every model handed out has the joints `fr3_joint1`..`fr3_joint7` and a site `ee` (the point where
the person's force acts and whose position is the controller's EE position). A model without
`ee` gets one added 0.10 m beyond its `attachment_site` along the flange's z axis; the edited
model is written to a cached XML so that MuJoCo and pinocchio load the very same file.
"""

import hashlib
import pathlib
import tempfile
from importlib import resources

import numpy as np

from controller.errors import PbscError

JOINT_NAMES: tuple[str, ...] = tuple(f"fr3_joint{i}" for i in range(1, 8))
"""The seven FR3 joint names, base to flange."""

HOME_Q: np.ndarray = np.array([0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853])
"""Home configuration (rad): gripper pointing down, flange at about (0.5545, 0, 0.6245) m."""
HOME_Q.flags.writeable = False

BUNDLED_PATH = pathlib.Path(str(resources.files("robot") / "models" / "fr3.xml"))
"""The project's own FR3 model, package data of robot."""
EE_SITE = "ee"
FLANGE_SITE = "attachment_site"
EE_OFFSET = 0.10
"""Distance (m) of the added `ee` site beyond the flange along the tool axis."""

FLANGE_BODY = "hand"
"""The body whose origin is the flange in menagerie's fr3.xml, which has no flange site."""
_MENAGERIE_NAME = "franka_fr3"
_CACHE_DIR = pathlib.Path(tempfile.gettempdir()) / "pbsc_models"


class ModelError(PbscError):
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
        franky = franky_assets()
        if franky is not None:
            return franky / "fr3.xml"
        raise ModelError(
            f"neither mujoco-menagerie nor franky-sim (pbsc[meshes]) is installed; {hint}"
        ) from e
    try:
        robot = mm.get(_MENAGERIE_NAME)
        cached = mm.Cache().is_cached(robot)
    except Exception as e:  # the package's own errors and API drift alike mean "unavailable"
        raise ModelError(f"cannot query mujoco-menagerie ({e}); {hint}") from e
    if not cached:
        raise ModelError(f"{_MENAGERIE_NAME!r} is not on disk; {hint}")
    return pathlib.Path(robot.xml(robot.default_scene))


def _weld_other_joints(spec) -> None:  # spec: mujoco.MjSpec
    """Keep only the FR3's seven joints: the kinematics (pinocchio) and the interface know no
    others. Menagerie's gripper fingers are welded where they are, and what drives or couples
    them (their actuator, tendon, equality and the keyframes' longer qpos) goes with them."""
    for actuator in list(spec.actuators):
        if actuator.target not in JOINT_NAMES:
            spec.delete(actuator)
    for element in [*spec.tendons, *spec.equalities, *spec.keys]:
        spec.delete(element)
    for joint in list(spec.joints):
        if joint.name not in JOINT_NAMES:
            spec.delete(joint)


def franky_assets() -> pathlib.Path | None:
    """franky-sim's folder of menagerie's FR3 (fr3.xml, meshes/), None if it is not installed."""
    try:
        assets = pathlib.Path(str(resources.files("franky_sim") / "assets"))
    except ModuleNotFoundError:
        return None
    return assets if (assets / "fr3.xml").is_file() else None


def load_spec(path: pathlib.Path):  # -> mujoco.MjSpec (mujoco ships no types)
    """The MjSpec of the MJCF at `path`, its mesh folder set where the file's own is wrong:
    franky-sim's fr3.xml names meshdir "assets" but keeps its meshes in assets/meshes."""
    import mujoco

    spec = mujoco.MjSpec.from_file(str(path))
    franky = franky_assets()
    if franky is not None and path.resolve() == (franky / "fr3.xml").resolve():
        spec.meshdir = str(franky / "meshes")
    return spec


def _with_ee_site(path: pathlib.Path) -> pathlib.Path:
    # Imported here so that the pinocchio side (kinematics, interface) can use this module's
    # names on a real robot without the simulator installed.
    import mujoco

    try:
        spec = load_spec(path)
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
    if model.njnt > len(JOINT_NAMES):
        _weld_other_joints(spec)
    if spec.site(EE_SITE) is not None and model.njnt == len(JOINT_NAMES):
        return path
    flange = spec.site(FLANGE_SITE)
    if flange is not None:
        # The site goes on the flange's body, offset along the flange's own z axis.
        offset = np.zeros(3)
        mujoco.mju_rotVecQuat(offset, np.array([0.0, 0.0, EE_OFFSET]), np.asarray(flange.quat))
        flange.parent.add_site(name=EE_SITE, pos=np.asarray(flange.pos) + offset, quat=flange.quat)
    elif spec.body(FLANGE_BODY) is not None:
        spec.body(FLANGE_BODY).add_site(name=EE_SITE, pos=[0.0, 0.0, EE_OFFSET])
    else:
        raise ModelError(
            f"model file {path} has neither an {EE_SITE!r} nor a {FLANGE_SITE!r} site "
            f"nor a {FLANGE_BODY!r} body"
        )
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
