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
