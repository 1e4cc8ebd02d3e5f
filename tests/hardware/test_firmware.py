"""The firmware app's C core, compiled with gcc and fed packets encoded by the Python codec."""

import os
import shutil
import subprocess

import numpy as np
import pytest

from mbrl_jax.hardware import packets

FW = os.path.join(os.path.dirname(packets.HEADER_PATH), "..")


@pytest.fixture(scope="module")
def core_bin(tmp_path_factory):
    if shutil.which("gcc") is None:
        pytest.skip("gcc not available")
    out = str(tmp_path_factory.mktemp("fw") / "test_core")
    src = [os.path.join(FW, "src", "mbrl_core.c"), os.path.join(FW, "test", "test_core.c")]
    flags = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-I" + os.path.join(FW, "src")]
    subprocess.run(["gcc", *flags, *src, "-o", out], check=True, capture_output=True, text=True)
    return out


def _run(binary, lines):
    r = subprocess.run(
        [binary],
        input="\n".join(lines) + "\n",
        capture_output=True,
        text=True,
        check=True,
        timeout=10,
    )
    return [line.split() for line in r.stdout.splitlines()]


def test_c_decoder_agrees_with_python(core_bin):
    rng = np.random.default_rng(1)
    cases = []
    for _ in range(100):
        pwm = rng.integers(0, 65536, 4)
        seq = int(rng.integers(0, 65536))
        flags = int(rng.choice([0, packets.FLAG_STOP, packets.FLAG_START]))
        cases.append(packets.encode_command(pwm, seq, flags))
    out = _run(core_bin, ["D " + c.hex() for c in cases])
    for c, row in zip(cases, out, strict=True):
        ref = packets.decode_command(c)
        assert row[0] == "D" and int(row[1]) == 0
        assert tuple(int(x) for x in row[2:6]) == ref.pwm
        assert int(row[6]) == ref.seq and int(row[7]) == ref.flags
    bad = _run(core_bin, ["D 000000000000"])  # 6 bytes
    assert int(bad[0][1]) == -1


def test_latch_and_watchdog(core_bin):
    wd = packets.APP_WATCHDOG_MS
    pkt = packets.encode_command([36000, 36000, 40000, 33000], 9).hex()
    out = _run(
        core_bin,
        [
            "O 0",  # nothing received: zero
            f"P 1000 {pkt}",
            "O 1050",
            f"O {1000 + wd}",
            f"O {1001 + wd}",  # fresh, edge, stale
            f"P 2000 {packets.encode_stop(10).hex()}",
            f"P 2010 {pkt}",
            "O 2020",  # latched
            f"P 3000 {packets.encode_command([36000] * 4, 11, packets.FLAG_START).hex()}",
            "O 3001",
            f"P 4294967290 {pkt}",
            "O 5",  # 32-bit tick wrap: 11 ms later is fresh
        ],
    )
    outs = [r[1:] for r in out if r[0] == "O"]
    assert outs[0] == ["0"] * 4
    assert outs[1] == ["36096", "36096", "39936", "33024"] and outs[2] == outs[1]
    assert outs[3] == ["0"] * 4
    assert outs[4] == ["0"] * 4  # the STOP latch holds against later commands
    assert outs[5] == ["36096"] * 4
    assert outs[6] == ["36096", "36096", "39936", "33024"]
