"""The joint table: URDF limits in LeRobot units, the sim <-> LeRobot mapping, LeRobot action keys."""

from __future__ import annotations

import math

import numpy as np
import pytest

from recast_rl.envs.so101.joints import DUAL_ARM, JOINT_NAMES, JointTable, urdf_joint_limits


def test_limits_come_from_the_urdf_in_lerobot_units():
    table = JointTable.for_arms()
    urdf = urdf_joint_limits()
    assert table.names == JOINT_NAMES
    # so101_new_calib.urdf: shoulder_pan +-1.91986 rad = +-110 deg; gripper -0.174533..1.74533 rad
    assert table.lower[0] == pytest.approx(-110.0, abs=1e-3) and table.upper[0] == pytest.approx(110.0, abs=1e-3)
    assert urdf["gripper"] == (-0.174533, 1.74533)
    body = ~table.is_gripper
    np.testing.assert_allclose(table.lower[body], np.rad2deg([urdf[j][0] for j in JOINT_NAMES[:5]]))
    np.testing.assert_allclose(table.upper[body], np.rad2deg([urdf[j][1] for j in JOINT_NAMES[:5]]))
    assert (table.lower[5], table.upper[5]) == (0.0, 100.0)


def test_sim_mapping_body_degrees_and_gripper_range():
    table = JointTable.for_arms()
    lerobot = np.array([90.0, -45.0, 0.0, 30.0, -180.0, 0.0])
    rad = table.to_sim(lerobot)
    np.testing.assert_allclose(rad[:5], [math.pi / 2, -math.pi / 4, 0.0, math.pi / 6, -math.pi])
    assert rad[5] == pytest.approx(-0.174533)  # gripper 0 (closed) = the URDF's lower limit
    assert table.to_sim(np.array([0, 0, 0, 0, 0, 100.0]))[5] == pytest.approx(1.74533)  # 100 (open) = upper
    assert table.to_sim(np.array([0, 0, 0, 0, 0, 50.0]))[5] == pytest.approx((1.74533 - 0.174533) / 2)
    batch = np.random.default_rng(0).uniform(table.lower, table.upper, size=(4, 6))  # [4, 6]
    np.testing.assert_allclose(table.from_sim(table.to_sim(batch)), batch)


def test_dual_arm_prefixes_like_bisofollower():
    table = JointTable.for_arms(DUAL_ARM)
    assert table.dim == 12
    assert table.action_keys[0] == "left_shoulder_pan.pos" and table.action_keys[6] == "right_shoulder_pan.pos"
    action = {k: float(i) for i, k in enumerate(table.action_keys)}
    np.testing.assert_array_equal(table.vector(action), np.arange(12.0))
    assert table.mapping(np.arange(12.0)) == action


def test_unknown_and_missing_action_keys_are_refused_by_name():
    table = JointTable.for_arms()
    action = {k: 0.0 for k in table.action_keys}
    with pytest.raises(KeyError, match=r"shoulder_pan\.vel"):
        table.vector(action | {"shoulder_pan.vel": 1.0})
    with pytest.raises(KeyError, match=r"left_gripper\.pos"):  # a dual-arm key on one arm
        table.vector(action | {"left_gripper.pos": 1.0})
    del action["gripper.pos"]
    with pytest.raises(KeyError, match=r"missing keys \['gripper.pos'\]"):
        table.vector(action)


def test_per_joint_values_plain_names_cover_both_arms():
    table = JointTable.for_arms(DUAL_ARM)
    values = table.per_joint({"gripper": 5.0, "left_shoulder_pan": 1.0}, "max", default=np.full(12, 9.0))
    assert values[5] == values[11] == 5.0 and values[0] == 1.0 and values[6] == 9.0
    with pytest.raises(KeyError, match="no value for joints"):
        table.per_joint({"gripper": 5.0}, "max_relative_target")
    with pytest.raises(KeyError, match="elbow"):
        table.per_joint({"elbow": 5.0}, "max_relative_target")


@pytest.mark.parametrize("arms", [(), ("left", "left"), ("", "right")])
def test_bad_arms_are_refused(arms):
    with pytest.raises(ValueError, match="arms="):
        JointTable.for_arms(arms)
