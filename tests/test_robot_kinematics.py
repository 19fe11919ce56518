"""Pinocchio kinematics of the `ee` site agree with MuJoCo's on the same MJCF."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given
from hypothesis import strategies as st

from robot.kinematics import VELOCITY_LIMITS, Kinematics, chain_kinematics, log3
from robot.model import BUNDLED_PATH, JOINT_NAMES, ModelError


def test_position_and_jacobian_match_mujoco_at_random_configurations():
    kin = Kinematics(BUNDLED_PATH)
    m = mujoco.MjModel.from_xml_path(str(BUNDLED_PATH))
    d = mujoco.MjData(m)
    site = m.site("ee").id
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    rng = np.random.default_rng(42)
    for q in rng.uniform(kin.lower, kin.upper, size=(50, 7)):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jacp, jacr, site)
        kin.update(q)
        np.testing.assert_allclose(kin.position, d.site_xpos[site], atol=1e-9)
        np.testing.assert_allclose(kin.rotation, d.site_xmat[site].reshape(3, 3), atol=1e-9)
        np.testing.assert_allclose(kin.linear_jacobian, jacp, atol=1e-9)
        np.testing.assert_allclose(kin.jacobian[3:], jacr, atol=1e-9)


def test_limits_come_from_the_reference():
    kin = Kinematics(BUNDLED_PATH)
    m = mujoco.MjModel.from_xml_path(str(BUNDLED_PATH))
    np.testing.assert_allclose(np.c_[kin.lower, kin.upper], m.jnt_range)
    np.testing.assert_array_equal(kin.velocity_limit, [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26])
    np.testing.assert_array_equal(kin.velocity_limit, VELOCITY_LIMITS)
    assert tuple(kin.model.names[1:]) == JOINT_NAMES


def test_the_compiled_chain_is_pinocchios_kinematics_at_random_configurations():
    kin = Kinematics(BUNDLED_PATH)
    position, rotation, jacobian = np.zeros(3), np.zeros((3, 3)), np.zeros((6, 7))
    rng = np.random.default_rng(43)
    for q in rng.uniform(kin.lower, kin.upper, size=(200, 7)):
        kin.update(q)
        chain_kinematics(q, *kin.chain, position, rotation, jacobian)
        np.testing.assert_allclose(position, kin.position, rtol=0, atol=1e-13)
        np.testing.assert_allclose(rotation, kin.rotation, rtol=0, atol=1e-13)
        np.testing.assert_allclose(jacobian, kin.jacobian, rtol=0, atol=1e-13)


@given(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), st.floats(0.0, np.pi - 1.01e-3))
def test_log3_is_pinocchios(axis, angle):
    """The rotation's own vector within 1e-12, pinocchio's within 1e-10 (near pi its acos
    loses digits: 3.4e-12 at pi - 0.005, where atan2 does not). Up to just short of the
    symmetric part's branch (theta >= pi - 1e-3, the next test's: at exactly pi - 1e-3 the angle
    found may round into it, 2.3e-8 off a zero axis component, hypothesis found)."""
    w = np.array(axis)
    if np.linalg.norm(w) < 1e-3:
        w = np.array([0.0, 0.0, 1.0])
    w *= angle / np.linalg.norm(w)
    rotation = np.ascontiguousarray(pin.exp3(w))
    out = np.zeros(3)
    log3(rotation, out)
    np.testing.assert_allclose(out, w, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out, pin.log3(rotation), rtol=0, atol=1e-10)


@pytest.mark.parametrize("gap", [1e-3, 1e-4, 1e-6])
def test_log3_near_pi_is_within_its_precision(gap):
    """Near pi the axis comes from the symmetric part: sqrt loses half the digits (the
    orientation error held at 1 kHz never comes near)."""
    w = np.array([1.0, 2.0, -2.0]) / 3.0 * (np.pi - gap)
    out = np.zeros(3)
    log3(np.ascontiguousarray(pin.exp3(w)), out)
    np.testing.assert_allclose(out, w, rtol=0, atol=1e-7)


def test_a_model_that_is_not_a_chain_about_z_is_refused(tmp_path):
    xml = BUNDLED_PATH.read_text().replace('name="fr3_joint4"', 'name="fr3_joint4" axis="1 0 0"', 1)
    path = tmp_path / "fr3.xml"
    path.write_text(xml)
    with pytest.raises(ModelError, match="serial chain"):
        Kinematics(path)
