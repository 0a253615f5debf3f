"""SafeArm: every command clamped to the speed limits and the workspace box (and logged), NaN refused."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from soundact.robot.arm import ArmState, FakeArm, SafeArm
from soundact.robot.errors import ArmError, WorkspaceError
from soundact.runtime.errors import UnsafeActionError

LOW, HIGH = (0.3, -0.3, 0.05), (0.7, 0.3, 0.4)


def safe(arm, **kw):
    kw = {"control_rate": 20.0, "max_speed": 0.2, **kw}
    return SafeArm(arm, LOW, HIGH, where="rig.yaml", **kw)


def test_speed_is_clamped_in_norm_and_per_axis(caplog):
    arm = FakeArm((0.5, 0.0, 0.2))
    s = safe(arm, max_axis_speed=0.16)  # 8 mm per step and axis, 10 mm per step in norm
    with caplog.at_level(logging.WARNING, logger="soundact.robot.arm"):
        s.move_relative([0.05, 0.0, 0.0])
        s.move_relative([0.003, 0.004, 0.0])  # 5 mm: inside both limits
        s.move_relative([0.008, 0.008, 0.0])  # 11.3 mm: over the norm only
    assert np.allclose(arm.commands[0], [0.008, 0, 0])
    assert np.allclose(arm.commands[1], [0.003, 0.004, 0.0])
    assert np.linalg.norm(arm.commands[2]) == pytest.approx(0.01)
    assert np.allclose(arm.commands[2][0], arm.commands[2][1])  # the direction is kept
    assert s.stats.clamped_speed == 2 and "exceeds" in caplog.text and "(clamped)" in caplog.text


def test_targets_outside_the_workspace_are_clamped_to_its_boundary():
    arm = FakeArm((0.69, 0.0, 0.06))
    s = safe(arm, max_speed=None)
    s.move_relative([0.02, 0.0, -0.03])
    assert np.allclose(arm.position, [0.7, 0.0, 0.05])
    assert s.stats.clamped_workspace == 1 and "outside the workspace low" in s.stats.log[0]
    for _ in range(10):  # pushing on: never out
        s.move_relative([0.02, 0.02, -0.02])
        assert np.all(arm.position <= np.array(HIGH) + 1e-12) and np.all(arm.position >= np.array(LOW) - 1e-12)


def test_nan_and_wrong_shapes_are_refused_before_the_arm_moves():
    arm = FakeArm()
    s = safe(arm)
    for bad in ([np.nan, 0, 0], [0, np.inf, 0], [0.0, 0.0]):
        with pytest.raises(UnsafeActionError):
            s.move_relative(bad)
    with pytest.raises(UnsafeActionError, match="rotation"):
        s.move_relative([0, 0, 0], [np.nan, 0, 0])
    assert arm.commands == []


def test_on_limit_stop_and_a_pose_outside_the_box_raise():
    arm = FakeArm((0.69, 0.0, 0.2))
    s = safe(arm, on_limit="stop")
    with pytest.raises(WorkspaceError, match=r"outside the workspace .*rig.yaml: workspace.*limits.on_limit: stop"):
        s.move_relative([0.005, 0.0, 0.0])  # inside: sent
        s.move_relative([0.009, 0.0, 0.0])  # would leave the box: refused
    assert len(arm.commands) == 1
    lost = FakeArm((0.9, 0.0, 0.2))
    with pytest.raises(WorkspaceError, match=r"end effector is at \[0.9, 0.0, 0.2\], outside"):
        safe(lost).move_relative([0, 0, 0])
    assert lost.commands == []


def test_state_vector_layouts():
    st = ArmState(np.array([1.0, 2.0, 3.0]), np.array([0, 0, 0, 1.0]), 0.5)
    assert st.vector(4).tolist() == [1, 2, 3, 0.5]
    assert st.vector(8).tolist() == [1, 2, 3, 0, 0, 0, 1, 0.5]
    with pytest.raises(ArmError, match="state_dim is 5"):
        st.vector(5)
    with pytest.raises(ArmError, match="reports no orientation"):
        ArmState(np.zeros(3)).vector(7)
