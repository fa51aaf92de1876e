"""The unicycle base driver: exact integration, non-holonomic by construction."""

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from drake_skin.station.base_driver import UnicycleBaseDriver, unicycle_step


@settings(derandomize=True, max_examples=200)
@given(v=st.floats(-1, 1), omega=st.floats(-2, 2), th=st.floats(-3.2, 3.2),
       dt=st.floats(1e-4, 0.1))
@example(v=1.0, omega=1.0875590736494101e-07, th=0.0, dt=0.0625)  # the radius form cancelled
def test_step_never_moves_sideways(v, omega, th, dt):
    # The displacement is a chord of the arc: its lateral part in the mid-heading frame is 0.
    pose = np.array([0.3, -0.2, th])
    new = unicycle_step(pose, v, omega, dt)
    d = new[:2] - pose[:2]
    mid = th + 0.5 * omega * dt
    lateral = -d[0] * np.sin(mid) + d[1] * np.cos(mid)
    assert abs(lateral) < 1e-12
    assert new[2] == pytest.approx(th + omega * dt)


def test_full_circle_returns_home():
    pose = np.zeros(3)
    for _ in range(1000):
        pose = unicycle_step(pose, 0.5, 2 * np.pi / 1.0, 1e-3)
    np.testing.assert_allclose(pose[:2], 0.0, atol=1e-9)
    assert pose[2] == pytest.approx(2 * np.pi)


def driven(twist):
    """A driver at pose (1, 2, 0.5) with ``twist`` fixed on its input, and its simulator."""
    from pydrake.systems.analysis import Simulator

    driver = UnicycleBaseDriver([1.0, 2.0, 0.5], period=1e-3)
    context = driver.CreateDefaultContext()
    driver.twist_input.FixValue(context, twist)
    return driver, context, Simulator(driver, context)


def test_system_integrates_twist_and_outputs_state():
    driver, context, simulator = driven([0.2, 0.0])
    simulator.AdvanceTo(1.0)
    out = driver.desired_state_output.Eval(context)
    np.testing.assert_allclose(out[:2], [1.0 + 0.2 * np.cos(0.5), 2.0 + 0.2 * np.sin(0.5)],
                               atol=1e-3)
    np.testing.assert_allclose(out[3:], [0.2 * np.cos(0.5), 0.2 * np.sin(0.5), 0.0])
    driver.twist_input.FixValue(context, [np.nan, 1.0])  # non-finite: holds still
    before = driver.pose_output.Eval(context).copy()
    simulator.AdvanceTo(1.1)
    np.testing.assert_allclose(driver.pose_output.Eval(context), before)


def test_standing_still_keeps_the_state_exactly():
    # Zero twist after motion: the first update zeroes the desired velocities, the
    # later ones keep pose and desired state bit for bit.
    driver, context, simulator = driven([0.3, 0.4])
    simulator.AdvanceTo(0.05)
    driver.twist_input.FixValue(context, [0.0, -0.0])
    simulator.AdvanceTo(0.0515)
    pose = driver.pose_output.Eval(context).copy()
    desired = driver.desired_state_output.Eval(context).copy()
    np.testing.assert_array_equal(desired, [*pose, 0.0, 0.0, 0.0])
    simulator.AdvanceTo(0.2)
    np.testing.assert_array_equal(driver.pose_output.Eval(context), pose)
    np.testing.assert_array_equal(driver.desired_state_output.Eval(context), desired)
    driver.twist_input.FixValue(context, [np.inf, 0.0])  # non-finite: as zero
    simulator.AdvanceTo(0.3)
    np.testing.assert_array_equal(driver.pose_output.Eval(context), pose)


def test_system_follows_unicycle_step_tick_by_tick():
    """The C++ driver's pose and desired state after each tick equal the pure
    unicycle_step of that tick's twist (to rounding), turning, straight and still."""
    from pydrake.systems.analysis import Simulator

    rng = np.random.default_rng(3)
    dt = 1e-3
    driver = UnicycleBaseDriver([0.4, -1.2, 2.9], period=dt)
    context = driver.CreateDefaultContext()
    fixed = driver.twist_input.FixValue(context, [0.0, 0.0])
    simulator = Simulator(driver, context)
    pose = np.array([0.4, -1.2, 2.9])
    for k in range(300):
        twist = rng.uniform([-0.5, -2.0], [0.5, 2.0]) * (k % 3 != 0)
        if k % 7 == 0:
            twist[1] = 0.0  # straight
        fixed.GetMutableData().set_value(twist)
        simulator.AdvanceTo((k + 0.5) * dt)  # exactly the tick at k dt
        pose = unicycle_step(pose, twist[0], twist[1], dt)
        np.testing.assert_allclose(driver.pose_output.Eval(context), pose, rtol=0, atol=1e-12)
        want = [*pose, twist[0] * np.cos(pose[2]), twist[0] * np.sin(pose[2]), twist[1]]
        np.testing.assert_allclose(driver.desired_state_output.Eval(context), want, rtol=0,
                                   atol=1e-12)
