"""Plant conventions (servo PD with feedforward, the person's force at the `ee` point) and the
force sensor model."""

import math

import mujoco
import numpy as np
import pytest

from controller.params import DT
from robot.model import BUNDLED_PATH, HOME_Q, ModelError
from robot.params import FORCE_DEADBAND, FR3_SENSOR, SENSORS, FrankaParams, SensorParams
from robot.plant import Plant, _direct, load_model
from robot.robot import Robot
from robot.sensor import NOISE_BLOCK, ForceSensor, apply_deadband


def test_ideal_sensor_reports_the_applied_force_exactly():
    sensor = ForceSensor(SensorParams())
    f = np.array([1.5, -2.0, 30.0])
    np.testing.assert_array_equal(sensor.measure(f), f)


def test_low_pass_step_response_is_the_exact_first_order_lag():
    fc = 20.0
    sensor = ForceSensor(SensorParams(bandwidth_hz=fc))
    f = np.array([10.0, 0.0, -5.0])
    for k in range(1, 51):
        y = sensor.measure(f)
        np.testing.assert_allclose(y, f * (1 - math.exp(-2 * math.pi * fc * k * DT)), rtol=1e-12)


def test_bias_and_noise_statistics_and_reproducibility():
    params = SensorParams(bias=(1.0, -2.0, 0.5), noise_std=0.5, seed=7)
    sensor = ForceSensor(params)
    readings = np.array([sensor.measure(np.zeros(3)) for _ in range(20000)])
    np.testing.assert_allclose(readings.mean(axis=0), params.bias, atol=0.02)
    np.testing.assert_allclose(readings.std(axis=0), 0.5, rtol=0.03)
    sensor.reset()
    np.testing.assert_array_equal(sensor.measure(np.zeros(3)), readings[0])


def test_noise_is_one_draw_of_three_per_sample_across_blocks():
    sensor = ForceSensor(SensorParams(noise_std=2.0, seed=3))
    n = 2 * NOISE_BLOCK + 5
    readings = np.array([sensor.measure(np.ones(3)) for _ in range(n)])
    rng = np.random.default_rng(3)
    expected = np.array([1.0 + 2.0 * rng.standard_normal(3) for _ in range(n)])
    np.testing.assert_array_equal(readings, expected)


def test_the_deadband_zeroes_a_reading_below_2_n_and_passes_one_above_as_the_arm_does():
    # the one definition of the real arm's path (robot.franka.person_force) and of the model
    assert FR3_SENSOR.deadband == FrankaParams().force_deadband == FORCE_DEADBAND == 2.0
    np.testing.assert_array_equal(apply_deadband(np.array([1.9, 0.0, 0.0]), 2.0), 0.0)
    np.testing.assert_array_equal(apply_deadband(np.array([0.0, 2.1, 0.0]), 2.0), (0, 2.1, 0))
    # the norm counts, not an axis: (1.5, 1.5, 0) is 2.12 N
    np.testing.assert_array_equal(apply_deadband(np.array([1.5, 1.5, 0.0]), 2.0), (1.5, 1.5, 0))
    sensor = ForceSensor(SensorParams(deadband=2.0))
    np.testing.assert_array_equal(sensor.measure(np.array([0.0, 0.0, -1.9])), 0.0)
    np.testing.assert_array_equal(sensor.measure(np.array([0.0, 0.0, -2.1])), (0.0, 0.0, -2.1))


def test_the_drift_is_a_random_walk_whose_std_grows_as_drift_sqrt_t():
    # 400 independent sensors (seeds) for 4 s each: the walk's std across them at t is
    # drift sqrt(t) per axis, and its increments over 1 s are uncorrelated with the past
    drift, n, steps = 0.5, 400, 4000
    walks = np.empty((n, steps, 3))
    for i in range(n):
        sensor = ForceSensor(SensorParams(drift=drift, seed=i))
        for k in range(steps):
            sensor.measure(np.zeros(3))
            walks[i, k] = sensor.drift
    for t in (1.0, 4.0):
        std = walks[:, round(t / DT) - 1].std(axis=0)
        np.testing.assert_allclose(std, drift * math.sqrt(t), rtol=0.1)
    first, second = walks[:, 999, 0], walks[:, 3999, 0] - walks[:, 999, 0]
    assert abs(np.corrcoef(first, second)[0, 1]) < 0.15
    # the drift is added to the reading, and starts from zero
    sensor = ForceSensor(SensorParams(drift=drift, seed=0))
    np.testing.assert_array_equal(sensor.measure(np.ones(3)), 1.0 + walks[0, 0])


def test_the_fr3_sensor_is_datasheet_noise_a_drifting_bias_and_the_deadband():
    assert SENSORS == {"ideal": SensorParams(), "fr3": FR3_SENSOR}
    assert FR3_SENSOR.noise_std == 0.035
    # the walk's std reaches the datasheet's force repeatability, 0.15 N, at the 60 s time cap
    assert FR3_SENSOR.drift * math.sqrt(60.0) == pytest.approx(0.15)
    sensor = ForceSensor(FR3_SENSOR.replace(deadband=0.0, drift=0.0, seed=5))
    readings = np.array([sensor.measure(np.zeros(3)) for _ in range(20000)])
    np.testing.assert_allclose(readings.std(axis=0), 0.035, rtol=0.03)
    sensor = ForceSensor(FR3_SENSOR.replace(seed=5))
    at_rest = np.array([sensor.measure(np.zeros(3)) for _ in range(5000)])
    np.testing.assert_array_equal(at_rest, 0.0)  # noise and drift stay under the dead-band
    pushed = np.array([sensor.measure(np.array([5.0, 0.0, 0.0])) for _ in range(5000)])
    np.testing.assert_allclose(pushed.mean(axis=0), (5.0, 0.0, 0.0), atol=0.1)


def test_the_same_seed_gives_the_same_stream_of_noise_and_drift():
    params = FR3_SENSOR.replace(deadband=0.0, seed=11)
    first = ForceSensor(params)
    a = np.array([first.measure(np.ones(3)) for _ in range(NOISE_BLOCK + 7)])
    second = ForceSensor(params)
    np.testing.assert_array_equal([second.measure(np.ones(3)) for _ in range(NOISE_BLOCK + 7)], a)
    first.reset()
    np.testing.assert_array_equal([first.measure(np.ones(3)) for _ in range(NOISE_BLOCK + 7)], a)
    other = ForceSensor(params.replace(seed=12))
    assert not np.array_equal(other.measure(np.ones(3)), a[0])


@pytest.fixture
def plant():
    p = Plant(BUNDLED_PATH)
    p.reset(HOME_Q)
    return p


def test_servo_holds_home_still(plant):
    for _ in range(500):
        plant.step(HOME_Q, np.zeros(7))
    np.testing.assert_allclose(plant.q, HOME_Q, atol=1e-6)
    assert plant.time == pytest.approx(0.5)


def test_velocity_feedforward_removes_the_damping_lag(plant):
    """A joint ramp at 0.2 rad/s: with qd_target the servo tracks it; without it the damping
    kv qd alone would pull the joint kv/kp * qd = 0.02 rad behind."""
    rate = 0.2
    q = HOME_Q.copy()
    qd = np.zeros(7)
    qd[0] = rate
    for _ in range(1000):
        q = q + qd * DT
        plant.step(q, qd)
    assert abs(plant.q[0] - q[0]) < 2e-3
    assert plant.qd[0] == pytest.approx(rate, rel=0.02)


def test_person_force_acts_at_the_ee_point(plant):
    """The generalised force of the applied wrench equals J_ee(q)^T f."""
    m, d = plant.model, plant.data
    f = np.array([10.0, -4.0, 6.0])
    plant.set_person_force(f)
    plant.step(HOME_Q, np.zeros(7))
    # xfrc_applied was set for the configuration just integrated; recompute it there.
    q_before = d.qpos.copy()
    d.qpos[:] = q_before - d.qvel * DT
    mujoco.mj_forward(m, d)
    jacp = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jacp, None, m.site("ee").id)
    body = m.site_bodyid[m.site("ee").id]
    jbp, jbr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacBodyCom(m, d, jbp, jbr, body)
    wrench = d.xfrc_applied[body]
    np.testing.assert_allclose(jbp.T @ wrench[:3] + jbr.T @ wrench[3:], jacp.T @ f, atol=1e-6)


def test_a_steady_push_deflects_the_ee_along_the_force(plant):
    m, d = plant.model, plant.data
    site = m.site("ee").id
    mujoco.mj_forward(m, d)
    start = d.site_xpos[site].copy()
    plant.set_person_force(np.array([0.0, 40.0, 0.0]))
    for _ in range(500):
        plant.step(HOME_Q, np.zeros(7))
    mujoco.mj_forward(m, d)
    shift = d.site_xpos[site] - start
    assert shift[1] > 0 and abs(shift[1]) > 3 * max(abs(shift[0]), abs(shift[2]))
    np.testing.assert_allclose(plant.sensor.measure(plant.person_force), [0.0, 40.0, 0.0])


def test_a_model_that_can_make_contacts_steps_through_the_bindings():
    xml = """<mujoco><worldbody><geom type="plane" size="1 1 .1"/>
      <body pos="0 0 .2"><freejoint/><geom size=".1"/></body></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    assert not _direct(model)
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert _direct(model)


def test_plants_of_one_file_share_its_model_and_step_their_own_data(plant, tmp_path):
    """One model per file and process (its time step DT), each plant's data its own: stepping
    one leaves the other where it is. A file rewritten since is loaded anew."""
    other = Plant(BUNDLED_PATH)
    other.reset(HOME_Q)
    assert other.model is plant.model and other.data is not plant.data
    assert plant.model.opt.timestep == DT
    plant.set_person_force(np.array([5.0, 0.0, 0.0]))
    for _ in range(100):
        plant.step(HOME_Q + 0.1, np.zeros(7))
    np.testing.assert_array_equal(other.q, HOME_Q)
    assert np.abs(plant.q - HOME_Q).max() > 0.01
    copy = tmp_path / "fr3.xml"
    copy.write_text(BUNDLED_PATH.read_text().replace('<mujoco model="', '<mujoco model="copy '))
    first = load_model(copy)
    assert load_model(copy) is first
    copy.write_text(copy.read_text() + "\n")
    assert load_model(copy) is not first
    with pytest.raises(ModelError, match="MuJoCo cannot load .*nope.xml"):
        load_model(tmp_path / "nope.xml")


def test_the_compiled_step_integrates_exactly_as_the_bindings(plant):
    assert plant.direct
    other = Plant(BUNDLED_PATH)
    other.reset(HOME_Q)
    other.direct = False
    q = HOME_Q + 0.05
    for p in (plant, other):
        p.set_person_force(np.array([3.0, -2.0, 1.0]))
        for _ in range(200):
            p.step(q, np.full(7, 0.1))
    np.testing.assert_array_equal(plant.data.qpos, other.data.qpos)
    np.testing.assert_array_equal(plant.data.qvel, other.data.qvel)


def test_a_robot_commands_alike_in_one_kernel_and_through_the_bindings():
    """`Robot.command` on a plant stepped in its kernel and on one stepped through the bindings
    (a model with contacts, as the menagerie's): the same joint states, bit for bit, through
    moves, an invalid command and a hold after the reflex trips."""
    robots = [Robot(), Robot()]
    robots[1].plant.direct = False
    v = np.array([0.05, -0.03, 0.02])
    for robot in robots:
        for k in range(300):
            robot.sense()
            robot.command(np.array([math.nan, 0.0, 0.0]) if k == 100 else v)
            assert robot.interface.invalid_input == (k == 100)
            if k == 200:
                robot.stop("a test's stop")
    kernel, bindings = robots
    np.testing.assert_array_equal(kernel.plant.data.qpos, bindings.plant.data.qpos)
    np.testing.assert_array_equal(kernel.plant.data.qvel, bindings.plant.data.qvel)
    np.testing.assert_array_equal(kernel.interface.q_target, bindings.interface.q_target)
    assert not kernel.interface.qd_target.any() and not bindings.interface.qd_target.any()


def test_a_command_that_is_not_a_3_vector_is_refused_by_name():
    robot = Robot()
    with pytest.raises(ValueError, match="3-vector"):
        robot.command(np.zeros(2))
