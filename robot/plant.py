"""The simulated world: MuJoCo at 1 ms steps, the FR3 joint servos and the person's force.

Servo: each joint has a position actuator, force kp (ctrl - q) - kv qd clamped to the torque
limit. Franka's joint controller is a PD on (q_target - q, qd_target - qd); adding kv qd_target
through `qfrc_applied` would put the feedforward outside the clamp, and since kv = kp / 10 is
stiff (kv qd alone exceeds 87 N m at 0.2 rad/s) the clamped actuator part saturates while the
unclamped feedforward does not, and the arm runs away. So the feedforward goes into ctrl:
ctrl = q_target + (kv / kp) qd_target gives kp (q_target - q) + kv (qd_target - qd), the same
PD, clamped as a whole and integrated implicitly by MuJoCo. (Within 0.1 qd_target of a joint
limit the ctrl range trims the feedforward, which only slows the approach to the limit.)

Person's force: it acts at the `ee` site point, on the site's body, through `xfrc_applied`,
which acts at the body's centre of mass, so the torque (p_site - p_com) x f is added. The step
is split (`mj_step1`, then the force, then `mj_step2`) so that both positions come from the
configuration being integrated, not the previous one.

The GIL: MuJoCo's Python bindings release it in every call, and the live server's other threads
(REST, feedback streams, Viser) then take it, for up to a switch interval each time, so a step
of microseconds could take milliseconds (docs/robot.md has the figures). So, where a MuJoCo
error cannot happen in a step (`_direct`), the whole step is one compiled kernel (`advance`)
that calls the MuJoCo library itself and keeps the GIL for its few microseconds.
"""

import os
import pathlib
import threading

import llvmlite.binding
import mujoco
import numpy as np
from numba import njit, types

from controller.params import DT
from robot.model import EE_SITE, JOINT_NAMES, ModelError
from robot.params import SensorParams
from robot.sensor import ForceSensor


def _consecutive(model_path: object, what: str, addresses: list[int]) -> slice:
    """The slice of `addresses`, which must be consecutive: reading through it in the 1 kHz
    loop gives a view (the compiled steps read and write MjData's arrays in place)."""
    if any(b != a + 1 for a, b in zip(addresses, addresses[1:], strict=False)):
        raise ModelError(f"{model_path}: the FR3's {what} are not consecutive: {addresses}")
    return slice(int(addresses[0]), int(addresses[-1]) + 1)


def _direct(model: mujoco.MjModel) -> bool:
    """Whether a step of `model` can go straight to the MuJoCo library (`advance`).

    Called directly, a MuJoCo error (mju_error) would end the process, where the bindings raise
    it. A step's errors are arena overflows, and without contacts the constraints are the joint
    limits at most: on the bundled FR3 with every limit active, 7.3 KB of a 13.6 MB arena. So
    the direct calls are used only when no two geoms can collide (contype/conaffinity, no
    explicit pairs, or contacts disabled) and the MuJoCo library file is found beside the
    bindings (`LIBRARY`).
    """
    collide = model.geom_contype[:, None] & model.geom_conaffinity[None, :]
    collide |= collide.T
    np.fill_diagonal(collide, 0)
    contacts_off = model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    return LIBRARY is not None and (contacts_off or (model.npair == 0 and not collide.any()))


@njit("void(f8[::1], f8[::1], f8[::1], f8[::1])", cache=True)
def apply_at_site(force, site, com, xfrc):
    """The force (N, (3,)) at the `site` point as the wrench `xfrc` (6,) at the body's centre
    of mass `com`: the force and the torque (site - com) x force."""
    fx, fy, fz = force[0], force[1], force[2]
    lx, ly, lz = site[0] - com[0], site[1] - com[1], site[2] - com[2]
    xfrc[0], xfrc[1], xfrc[2] = fx, fy, fz
    xfrc[3], xfrc[4], xfrc[5] = ly * fz - lz * fy, lz * fx - lx * fz, lx * fy - ly * fx


LIBRARY = next(
    (f for pattern in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll")
     for f in pathlib.Path(mujoco.__file__).parent.glob(pattern)),
    None,
)  # fmt: skip
"""The MuJoCo library the bindings load, which `advance` calls (None: not found; every MuJoCo
wheel has it beside the bindings, and robot/robot.py's kernels need it)."""
if LIBRARY is not None:
    # the same file the bindings loaded: its symbols for the kernels, resolved by name, so that
    # numba's cache keeps no address of this process
    llvmlite.binding.load_library_permanently(str(LIBRARY))
    _mj_step1 = types.ExternalFunction("mj_step1", types.void(types.intp, types.intp))
    _mj_step2 = types.ExternalFunction("mj_step2", types.void(types.intp, types.intp))

    @njit("void(i8, i8, f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1])",
          cache=True)  # fmt: skip
    def advance(model, data, ctrl, lead, q_target, qd_target, force, site, com, xfrc):
        """One `Plant.step` of (model, data) (their addresses, `_direct` models only): the
        servos' ctrl (7,) from the targets and `lead` (kv / kp), mj_step1, the person's
        `force` at the `site` (`apply_at_site`), mj_step2."""
        for i in range(ctrl.shape[0]):
            ctrl[i] = q_target[i] + lead[i] * qd_target[i]
        _mj_step1(model, data)
        apply_at_site(force, site, com, xfrc)
        _mj_step2(model, data)


_models: dict[tuple[str, int, int], mujoco.MjModel] = {}
"""The models this process has loaded, by file: its real path, modification time (ns) and size."""
_models_lock = threading.Lock()


def load_model(model_path: str | pathlib.Path) -> mujoco.MjModel:
    """The MuJoCo model of the MJCF `model_path`, its time step DT (ModelError if MuJoCo cannot
    load it). Loaded once per process and file, and shared by its plants: MuJoCo only reads a
    model while it steps (each plant steps a data of its own, as MuJoCo's threads do), and one
    model's arrays in the CPU's caches serve all the sessions a loop process steps, not a copy
    each (docs/live.md, "One model per loop process")."""
    try:
        stat = os.stat(model_path)
        key = (os.path.realpath(model_path), stat.st_mtime_ns, stat.st_size)
    except OSError:
        key = None  # MuJoCo says what is wrong with it
    with _models_lock:
        model = _models.get(key) if key is not None else None
        if model is None:
            try:
                model = mujoco.MjModel.from_xml_path(str(model_path))
            except Exception as e:
                raise ModelError(f"MuJoCo cannot load {model_path}: {e}") from e
            model.opt.timestep = DT
            if key is not None:
                _models[key] = model
    return model


class Plant:
    """One simulated FR3 with its servos, the person's force and the force sensor."""

    def __init__(
        self,
        model_path: str | pathlib.Path,
        sensor: SensorParams = SensorParams(),  # noqa: B008 (frozen, immutable)
    ) -> None:
        """Step the model of `model_path` (an MJCF from `resolve_model`, `load_model`'s), with
        a data of its own."""
        self.model = m = load_model(model_path)
        self.data = mujoco.MjData(m)
        joints = [m.joint(name) for name in JOINT_NAMES]
        self._qpos = _consecutive(model_path, "joint positions", [j.qposadr[0] for j in joints])
        self._dof = _consecutive(model_path, "joint velocities", [j.dofadr[0] for j in joints])
        actuators = []
        for j in joints:
            found = np.flatnonzero(
                (m.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT) & (m.actuator_trnid[:, 0] == j.id)
            )
            if len(found) != 1:
                raise ModelError(f"{model_path}: joint {j.name} needs exactly one actuator")
            actuators.append(found[0])
        self._act = _consecutive(model_path, "joint actuators", actuators)
        self.kp = m.actuator_gainprm[self._act, 0].copy()
        """Servo position gains (N m/rad), from the actuators."""
        self.kv = -m.actuator_biasprm[self._act, 2].copy()
        """Servo velocity gains (N m s/rad), from the actuators' affine bias."""
        if not (np.all(self.kp > 0) and np.allclose(m.actuator_biasprm[self._act, 1], -self.kp)):
            raise ModelError(f"{model_path}: the joint actuators are not position servos")
        self._lead = self.kv / self.kp
        self._site = m.site(EE_SITE).id
        self._body = int(m.site_bodyid[self._site])
        # rows of MjData's arrays, which live as long as it: no indexing in the step
        self._site_xpos = self.data.site_xpos[self._site]
        self._body_com = self.data.xipos[self._body]
        self._body_xfrc = self.data.xfrc_applied[self._body]
        self.person_force = np.zeros(3)
        """Force the person applies at the `ee` site (N, world axes), held until changed."""
        self.sensor = ForceSensor(sensor)
        self.direct = _direct(m)
        """Whether each step is one `advance` kernel call (else through the bindings)."""
        self.advance_args = (m._address, self.data._address, self.data.ctrl[self._act], self._lead)
        """The first arguments of `advance` for this plant (`direct` ones): the model's and the
        data's addresses, the actuators' ctrl (a view) and the servo lead."""
        self.site_args = self._site_xpos, self._body_com, self._body_xfrc
        """The `site`, `com` and `xfrc` arguments of `advance` (views of MjData's rows)."""
        self.joint_qpos = self.data.qpos[self._qpos]
        """The joints' positions (rad, (7,)): a view of MjData's, live."""
        self.joint_qvel = self.data.qvel[self._dof]
        """The joints' velocities (rad/s, (7,)): a view of MjData's, live."""
        self.reset(np.zeros(7))

    def reset(self, q: np.ndarray) -> None:
        """At rest at joint configuration `q` (rad, (7,)), servos holding it, no force."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qpos] = q
        self.data.ctrl[self._act] = q
        self.person_force[:] = 0.0
        self.sensor.reset()
        mujoco.mj_forward(self.model, self.data)

    def set_sensor(self, sensor: SensorParams) -> None:
        """Measure through the sensor model of `sensor` from now on, at rest until it
        advances (the same `ForceSensor`, whose arrays the compiled steps hold)."""
        self.sensor.configure(sensor)

    def set_person_force(self, force: np.ndarray) -> None:
        """Set the person's force (N, (3,), world axes) acting from the next step on."""
        self.person_force[:] = force

    def step(self, q_target: np.ndarray, qd_target: np.ndarray) -> None:
        """Advance DT with servo targets `q_target` (rad) and `qd_target` (rad/s), (7,) each."""
        if self.direct:
            targets = (np.require(v, float, ("C", "W")) for v in (q_target, qd_target))
            # (numba types a kernel's call as one of no arguments)
            forces = self.person_force, *self.site_args
            advance(*self.advance_args, *targets, *forces)  # type: ignore[call-arg]
            return
        self.data.ctrl[self._act] = q_target + self._lead * qd_target
        mujoco.mj_step1(self.model, self.data)
        apply_at_site(self.person_force, self._site_xpos, self._body_com, self._body_xfrc)
        mujoco.mj_step2(self.model, self.data)

    @property
    def q(self) -> np.ndarray:
        """Measured joint positions (rad, (7,), a copy)."""
        return self.data.qpos[self._qpos].copy()

    @property
    def qd(self) -> np.ndarray:
        """Measured joint velocities (rad/s, (7,), a copy)."""
        return self.data.qvel[self._dof].copy()

    @property
    def time(self) -> float:
        """Simulated time (s)."""
        return self.data.time

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings raised so far, by name, those with a non-zero count only."""
        return {
            mujoco.mjtWarning(i).name: int(w.number)
            for i, w in enumerate(self.data.warning)
            if w.number
        }
