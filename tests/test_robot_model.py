"""The FR3 models: every available one compiles and steps cleanly; the bundled one carries the
numbers of reference/fr3.md; `resolve_model` explains what is wrong with a bad model."""

import re

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from robot.model import BUNDLED_PATH, HOME_Q, JOINT_NAMES, ModelError, resolve_model


def _menagerie():
    try:
        return resolve_model("menagerie")
    except ModelError as e:
        pytest.skip(f"menagerie model unavailable: {e}")


MODELS = {"bundled": lambda: resolve_model("bundled"), "menagerie": _menagerie}


@pytest.mark.parametrize("name", MODELS)
def test_model_compiles_and_steps_without_warnings(name):
    model = mujoco.MjModel.from_xml_path(str(MODELS[name]()))
    data = mujoco.MjData(model)
    qpos = [model.joint(j).qposadr[0] for j in JOINT_NAMES]
    data.qpos[qpos] = HOME_Q
    rng = np.random.default_rng(0)
    low, high = model.actuator_ctrlrange.T
    for _ in range(int(2.0 / model.opt.timestep)):
        data.ctrl[:] = np.clip(data.qpos[qpos] + 0.05 * rng.standard_normal(model.nu), low, high)
        mujoco.mj_step(model, data)
    assert all(w.number == 0 for w in data.warning), [w.number for w in data.warning]
    assert np.isfinite(data.qpos).all()


def test_bundled_model_carries_the_reference_numbers():
    m = mujoco.MjModel.from_xml_path(str(BUNDLED_PATH))
    assert m.opt.timestep == 0.001
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    masses = [m.body(f"fr3_link{i}").mass[0] for i in range(1, 8)]
    np.testing.assert_allclose(
        masses, [2.92747, 2.93554, 2.2449, 2.6156, 2.32712, 1.81704, 0.627143]
    )
    kp = [4500, 4500, 3500, 3500, 2000, 2000, 2000]
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], kp)
    kp_kv = np.c_[np.zeros(7), -np.array(kp), -np.array(kp) / 10]
    np.testing.assert_allclose(m.actuator_biasprm[:, :3], kp_kv)
    np.testing.assert_allclose(m.actuator_ctrlrange, m.jnt_range)
    np.testing.assert_allclose(m.actuator_forcerange[:, 1], [87] * 4 + [12] * 3)
    np.testing.assert_allclose(m.dof_armature, [0.195] * 4 + [0.074] * 3)
    np.testing.assert_allclose(m.dof_frictionloss, [1.137] * 4 + [0.763, 0.44, 0.248])
    np.testing.assert_allclose(m.dof_damping, 0.21)
    arm = m.body_rootid == m.body("fr3_link0").id
    assert np.all(m.geom_contype[m.geom_bodyid != 0] == 0)
    assert np.all(m.geom_conaffinity[m.geom_bodyid != 0] == 0)
    np.testing.assert_array_equal(m.body_gravcomp[arm & (m.body_dofnum > 0)], 1.0)


def test_gripper_and_forearm_add_no_mass():
    with_hand = mujoco.MjModel.from_xml_path(str(BUNDLED_PATH))
    stripped = re.sub(r'<geom (class="hand" |name="forearm")[^>]*/>', "", BUNDLED_PATH.read_text())
    bare = mujoco.MjModel.from_xml_string(stripped)
    assert bare.ngeom == with_hand.ngeom - 4
    np.testing.assert_array_equal(bare.body_mass, with_hand.body_mass)
    np.testing.assert_array_equal(bare.body_inertia, with_hand.body_inertia)


def test_home_keyframe_flange_and_ee():
    m = mujoco.MjModel.from_xml_path(str(BUNDLED_PATH))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.qpos, HOME_Q)
    np.testing.assert_allclose(d.site("attachment_site").xpos, [0.5545, 0, 0.6245], atol=5e-4)
    # The tool axis points down at home: ee is 0.10 m below the flange, inside the forearm.
    np.testing.assert_allclose(
        d.site("ee").xpos, d.site("attachment_site").xpos - [0, 0, 0.10], atol=1e-9
    )
    np.testing.assert_allclose(d.geom("forearm").xpos, d.site("ee").xpos, atol=1e-9)


def test_missing_file_is_named(tmp_path):
    path = tmp_path / "nope.xml"
    with pytest.raises(ModelError, match="nope.xml does not exist"):
        resolve_model(str(path))


def test_wrong_joints_are_named(tmp_path):
    path = tmp_path / "renamed.xml"
    path.write_text(BUNDLED_PATH.read_text().replace("fr3_joint3", "elbow"))
    with pytest.raises(ModelError, match=r"renamed.xml lacks the hinge joint\(s\) fr3_joint3"):
        resolve_model(str(path))


def test_unparsable_file_is_named(tmp_path):
    path = tmp_path / "broken.xml"
    path.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ModelError, match="broken.xml does not compile"):
        resolve_model(str(path))


def test_ee_site_is_added_beyond_the_flange_when_missing(tmp_path):
    path = tmp_path / "no_ee.xml"
    path.write_text(re.sub(r'<site name="ee"[^>]*/>', "", BUNDLED_PATH.read_text()))
    resolved = resolve_model(str(path))
    assert resolved != path
    m = mujoco.MjModel.from_xml_path(str(resolved))
    d = mujoco.MjData(m)
    q = np.random.default_rng(1).uniform(*m.jnt_range.T)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    flange = d.site("attachment_site")
    expected = flange.xpos + flange.xmat.reshape(3, 3) @ [0, 0, 0.10]
    np.testing.assert_allclose(d.site("ee").xpos, expected, atol=1e-12)
    pm = pin.buildModelFromMJCF(str(resolved))
    pd = pm.createData()
    pin.framesForwardKinematics(pm, pd, q)
    np.testing.assert_allclose(pd.oMf[pm.getFrameId("ee")].translation, expected, atol=1e-9)


def test_menagerie_never_downloads():
    """Offline, the menagerie choice either resolves to files on disk or says how to get them."""
    try:
        path = resolve_model("menagerie")
    except ModelError as e:
        assert "franka_fr3" in str(e) and "online" in str(e)
    else:
        assert path.is_file()
