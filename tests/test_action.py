import numpy as np
import pytest

from tgm.core.action import (
    ACTION_DIM,
    ROTATION_BINS,
    Action,
    bins_to_euler,
    decode_rotation,
    encode_rotation,
    euler_to_bins,
)
from tgm.core.geometry import canonical_euler, euler_to_quat, quat_angle, quat_to_euler

HALF_BIN = np.deg2rad(2.5)


def test_action_array_round_trip():
    a = Action((0.1, -0.2, 0.3), (0.4, -0.5, 0.6), True, False)
    arr = a.to_array()
    assert arr.shape == (ACTION_DIM,) and arr.dtype == np.float32
    b = Action.from_array(arr)
    assert np.allclose(b.position, a.position) and np.allclose(b.euler, a.euler, atol=1e-6)
    assert b.gripper_open is True and b.ignore_collisions is False
    with pytest.raises(ValueError):
        Action.from_array(np.zeros(7))


def test_quaternion_euler_round_trip_random_orientations():
    rng = np.random.default_rng(0)
    for _ in range(200):
        e = rng.uniform([-np.pi, -np.pi / 2 + 0.01, -np.pi], [np.pi, np.pi / 2 - 0.01, np.pi])
        assert np.allclose(quat_to_euler(euler_to_quat(e)), e, atol=1e-7)


def test_rotation_coding_round_trip_within_half_a_bin():
    rng = np.random.default_rng(1)
    for _ in range(300):
        e = rng.uniform([-np.pi, -1.4, -np.pi], [np.pi, 1.4, np.pi])
        bins = encode_rotation(e)
        assert bins.dtype == np.int64 and ((bins >= 0) & (bins < ROTATION_BINS)).all()
        back = decode_rotation(bins)
        diff = np.abs((back - canonical_euler(e) + np.pi) % (2 * np.pi) - np.pi)
        assert (diff <= HALF_BIN + 1e-9).all()
        # and the decoded orientation is close to the original one (3 half-bins at most, per axis)
        assert quat_angle(euler_to_quat(back), euler_to_quat(e)) < 3 * HALF_BIN + 1e-6


def test_bin_centres_decode_and_reencode_exactly():
    bins = np.arange(ROTATION_BINS)
    assert np.array_equal(euler_to_bins(bins_to_euler(bins)), bins)


def test_bin_edges():
    step = np.deg2rad(5.0)
    # -180 deg is the left edge of bin 0; +180 deg wraps to -180 (bin 0); just below +180 is the last bin
    assert euler_to_bins([-np.pi])[0] == 0
    assert euler_to_bins([np.pi])[0] == 0
    assert euler_to_bins([np.pi - 1e-6])[0] == ROTATION_BINS - 1
    # an exact edge belongs to the bin on its right, even after floating-point arithmetic on the angle
    for i in range(1, ROTATION_BINS):
        assert euler_to_bins([-np.pi + i * step])[0] == i
        assert euler_to_bins([-np.pi + i * step - 1e-6])[0] == i - 1
    # angles outside [-pi, pi) wrap
    assert euler_to_bins([3 * np.pi + 0.01])[0] == euler_to_bins([np.pi + 0.01])[0] == 0
    assert euler_to_bins([0.0])[0] == ROTATION_BINS // 2


@pytest.mark.parametrize("pitch", [np.pi / 2, -np.pi / 2])
def test_gimbal_case_codes_the_same_orientation(pitch):
    # at pitch = +-90 deg roll and yaw are not unique: (r, p, y) and (r + t, p, y +- t) are one orientation.
    # Equal orientations must get equal codes, and the decoded code must be the orientation (within bins).
    a = (0.3, pitch, 0.5)
    sign = 1.0 if pitch > 0 else -1.0
    b = (0.3 + 0.4, pitch, 0.5 + sign * 0.4)
    assert quat_angle(euler_to_quat(a), euler_to_quat(b)) < 1e-6
    for e in (a, b):  # the canonical triple is the same orientation
        assert quat_angle(euler_to_quat(canonical_euler(e)), euler_to_quat(e)) < 1e-6
    ca, cb = encode_rotation(a), encode_rotation(b)
    assert np.array_equal(ca, cb)
    back = euler_to_quat(decode_rotation(ca))
    # near the gimbal pole the bin quantisation of the three axes is not independent; stay within 3 half-bins
    assert quat_angle(back, euler_to_quat(a)) < 3 * HALF_BIN + 1e-6
