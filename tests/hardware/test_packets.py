"""The wire codec: round trips, byte layouts worked out by hand, and the generated C header."""

import math
import struct

import numpy as np
import pytest

from sim import packets


def test_command_layout_by_hand():
    # m1..m4 high bytes 0x8D, 0x8F, 0x9B, 0x82 of the authors' equilibrium PWMs, seq 0x1234
    b = packets.encode_command([36334, 36847, 39682, 33483], 0x1234)
    assert b == bytes([0x8D, 0x8F, 0x9B, 0x82, 0x34, 0x12, 0x00])
    assert len(b) == packets.COMMAND_SIZE == 7


def test_command_round_trip_on_the_256_grid():
    rng = np.random.default_rng(0)
    for _ in range(200):
        hi = rng.integers(0, 256, 4)
        seq = int(rng.integers(0, 65536))
        cmd = packets.decode_command(packets.encode_command(hi * 256, seq))
        assert cmd.pwm == tuple(int(h) << 8 for h in hi)
        assert cmd.seq == seq and cmd.flags == 0


def test_rounding_wrap_and_clip():
    # floored as the firmware applies a 16-bit PWM (its high byte), clipped to the grid
    assert packets.decode_command(packets.encode_command([255, 256, 65535, 70000], 0)).pwm == (
        0,
        256,
        65280,
        65280,
    )
    assert packets.decode_command(packets.encode_command([0] * 4, 65536 + 5)).seq == 5


def test_stop_and_start_flags():
    stop = packets.decode_command(packets.encode_stop(7))
    assert stop.stop and not stop.start and stop.pwm == (0, 0, 0, 0)
    # a STOP decodes to zero whatever its PWM bytes hold
    raw = struct.pack(packets.COMMAND_FORMAT, 0xFFFFFFFF, 1, packets.FLAG_STOP)
    assert packets.decode_command(raw).pwm == (0, 0, 0, 0)
    start = packets.decode_command(packets.encode_command([1000] * 4, 1, packets.FLAG_START))
    assert start.start and not start.stop


def test_bad_input():
    with pytest.raises(ValueError):
        packets.encode_command([np.nan, 0, 0, 0], 0)
    with pytest.raises(ValueError):
        packets.decode_command(b"\x00" * 6)


def test_log_blocks_fit_and_round_trip():
    assert struct.calcsize(packets.block_format(packets.APP_BLOCK)) == 26
    assert struct.calcsize(packets.block_format(packets.PARAM_STATE_BLOCK)) == 26
    values = {v.name: 0.0 for v in packets.APP_BLOCK}
    values.update(
        {
            "gyro.x": 123.4,
            "stabilizer.roll": -12.5,
            "acc.z": 1.0,
            "pm.vbat": 3.9,
            "mbrl.seq": 4242,
            "mbrl.pwm": packets.pack_pwm_hi([36334, 0, 256, 65535]),
        }
    )
    data = packets.encode_log_values(packets.APP_BLOCK, values)
    s = packets.decode_app_block(packets.decode_log_values(packets.APP_BLOCK, data), 99, 1.5)
    assert s.seq == 4242 and s.t_fw_ms == 99 and s.t_host == 1.5
    np.testing.assert_allclose(s.state[[0, 3, 8]], [123.4, -12.5, 9.81], rtol=1e-3)
    np.testing.assert_array_equal(s.pwm, [36096, 0, 256, 65280])
    assert abs(s.vbat - 3.9) < 2e-3


def test_generated_header_matches_spec():
    with open(packets.HEADER_PATH) as f:
        on_disk = f.read()
    assert on_disk == packets.c_header(), (
        "firmware header is stale: python -m sim.packets --write-header"
    )


def test_zrange_decodes_to_metres_and_out_of_range_to_nan():
    assert packets.decode_zrange({"range.zrange": 0}) == 0.0
    assert packets.decode_zrange({"range.zrange": 1234}) == pytest.approx(1.234)
    assert packets.decode_zrange({"range.zrange": packets.ZRANGE_OUTLIER_MM - 1}) < 5.0
    assert math.isnan(packets.decode_zrange({"range.zrange": packets.ZRANGE_OUTLIER_MM}))
    assert math.isnan(packets.decode_zrange({"range.zrange": 65535}))
    for bad in ({}, {"range.zrange": float("nan")}, {"range.zrange": -1}, {"range.zrange": 70000}):
        with pytest.raises(packets.PacketError):
            packets.decode_zrange(bad)
    raw = packets.encode_log_values(packets.HEIGHT_BLOCK, {"range.zrange": 812})
    assert len(raw) == 2
    assert packets.decode_zrange(packets.decode_log_values(packets.HEIGHT_BLOCK, raw)) == 0.812


# ---- the velocity block and its frames --------------------------------------------------------
def test_body_to_heading_by_hand():
    """Worked out on paper, in the firmware's signs: positive logged pitch RAISES the nose
    (``stabilizer.pitch``), positive roll lifts the left side."""
    s30, c30 = 0.5, math.sqrt(3) / 2
    h = packets.body_to_heading
    # nose up 30 deg: flying along the body's x climbs, its z axis leans back
    np.testing.assert_allclose(h([1.0, 0.0, 0.0], 0.0, 30.0), [c30, 0.0, s30], atol=1e-15)
    np.testing.assert_allclose(h([0.0, 0.0, 1.0], 0.0, 30.0), [-s30, 0.0, c30], atol=1e-15)
    np.testing.assert_allclose(h([1.0, 0.0, 0.0], 0.0, -30.0), [c30, 0.0, -s30], atol=1e-15)
    np.testing.assert_allclose(h([0.0, 1.0, 0.0], 90.0, 0.0), [0.0, 0.0, 1.0], atol=1e-15)
    # rolled 90 deg, then nose down 90 deg: body y (up after the roll) is tipped forward
    np.testing.assert_allclose(h([0.0, 1.0, 0.0], 90.0, -90.0), [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(h([2.0, -1.0, 0.5], 0.0, 0.0), [2.0, -1.0, 0.5])


def test_body_to_heading_is_the_state_attitude_without_its_yaw():
    """Against the simulator's own rotation: the body-to-world matrix of the quaternion whose
    logged angles the 9-dim state holds (sim.sensors.log_euler, as read_obs: the ZYX angles with
    the pitch negated), with the yaw turned back, takes a body-frame velocity where
    body_to_heading of those logged angles does."""
    import jax.numpy as jnp

    from sim import dynamics
    from sim.sensors import log_euler

    rng = np.random.default_rng(0)
    rpy = rng.uniform(-1, 1, (64, 3)) * [1.4, 1.4, 3.1]
    q = dynamics.quat_from_euler(jnp.asarray(rpy))
    np.testing.assert_allclose(np.asarray(dynamics.euler_from_quat(q)), rpy, atol=1e-5)
    rot = np.asarray(dynamics.quat_to_mat(q), np.float64)
    v = rng.normal(0, 1, (64, 3))
    c, s = np.cos(rpy[:, 2]), np.sin(rpy[:, 2])
    world = np.einsum("nij,nj->ni", rot, v)
    heading = np.stack([c * world[:, 0] + s * world[:, 1], -s * world[:, 0] + c * world[:, 1],
                        world[:, 2]], -1)  # fmt: skip
    logged = np.asarray(log_euler(q), np.float64)
    np.testing.assert_allclose(logged[:, 1], -np.rad2deg(rpy[:, 1]), atol=1e-3)
    got = packets.body_to_heading(v, logged[:, 0], logged[:, 1])
    np.testing.assert_allclose(got, heading, atol=1e-5)  # the float32 quaternion's precision


def test_body_to_heading_round_trips():
    rng = np.random.default_rng(1)
    v = rng.normal(0, 2, (1000, 3))
    roll, pitch = rng.uniform(-180, 180, 1000), rng.uniform(-90, 90, 1000)
    body = packets.body_to_heading(v, roll, pitch, inverse=True)
    assert np.abs(body - v).max() > 0.5  # it did turn them
    np.testing.assert_allclose(packets.body_to_heading(body, roll, pitch), v, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(body, axis=-1), np.linalg.norm(v, axis=-1))


def test_velocity_block_decodes_to_the_heading_frame():
    """The simulated firmware's encoding (heading -> body with the sample's angles, float32 on
    the wire) decoded by the host gives the heading-frame velocity back."""
    assert struct.calcsize(packets.block_format(packets.VELOCITY_BLOCK)) == 20
    heading, roll, pitch = np.array([0.31, -0.12, 0.45]), -7.25, 12.5
    body = packets.body_to_heading(heading, roll, pitch, inverse=True)
    names = [v.name for v in packets.VELOCITY_BLOCK]
    raw = packets.encode_log_values(
        packets.VELOCITY_BLOCK, dict(zip(names, [*body, roll, pitch], strict=True))
    )
    values = packets.decode_log_values(packets.VELOCITY_BLOCK, raw)
    np.testing.assert_allclose(packets.decode_velocity(values), heading, atol=1e-6)
    for bad in ({**values, "kalman.statePY": float("nan")}, {k: values[k] for k in names[1:]}):
        with pytest.raises(packets.PacketError):
            packets.decode_velocity(bad)
    sample = packets.StateSample(np.zeros(9, np.float32), 3.9, 1, np.zeros(4), 0, 0.0)
    assert math.isnan(sample.vel_x) and math.isnan(sample.vel_y) and math.isnan(sample.vel_z)
