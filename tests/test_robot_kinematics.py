"""Pinocchio kinematics of the `ee` site agree with MuJoCo's on the same MJCF."""

import mujoco
import numpy as np

from robot.kinematics import VELOCITY_LIMITS, Kinematics
from robot.model import BUNDLED_PATH, JOINT_NAMES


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
