"""Packet fuzz: random and mutated CRTP packets at the simulated Crazyflie and at the host decoder.

Robot side: a :class:`~mbrl_jax.hardware.sim_server.SimServer` (the simulated Crazyflie, MuJoCo C
physics) on a loopback port gets ``--n`` datagrams from :func:`robot_packets`: random bytes of
every length to every port, and mutations of well-formed packets (the project's 7-byte command
on CRTP 13/2 cut, extended, re-addressed or with flipped bytes; log, TOC, param-read and link
packets cut or extended). Every 100 datagrams an echo (CRTP 15/0) must come back: the server is
alive (when it is not, the crash is counted with the server's last error and a fresh server
takes the rest).
At the end its record of applied PWMs must hold, for every change the app caused, the PWMs of a
well-formed command that was sent (a 7-byte payload on 13/2 is a command whatever its bytes), and
no non-zero PWMs from any other source. Param writes (2/2) and supervisor/arming packets (9/1, 13/0)
are left out of the random headers: they are well-formed commands of the stock protocol (a
random one may legitimately switch ``motorPowerSet`` on or lock the robot).

Host side: ``--n`` log payloads from :func:`host_payloads` (random bytes, cut/extended/bit-flipped
app log samples, NaN/inf values) go through cflib's own ``LogConfig.unpack_log_data`` (what the
host's cflib does with a log packet) into :func:`sim.packets.decode_app_block`.
cflib raises ``struct.error`` on a short payload (its packet handler logs and drops it); the
decoder must raise :class:`~sim.packets.PacketError` or return a sample whose
values are all finite; anything else is a crash::

    python -m benchmarks.packet_fuzz            # 10,000 each
    python -m benchmarks.packet_fuzz --n 2000 --side host
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import select
import socket
import struct
import tempfile
import time

import numpy as np

from sim import packets

CMD_HEADER = (packets.PORT_PLATFORM << 4) | (3 << 2) | packets.CHANNEL_APP
ECHO_HEADER = (15 << 4) | (3 << 2) | 0
# left out of random headers (see the module docstring): param write, supervisor, legacy arming
EXCLUDED = {(2, 2), (9, 1), (13, 0)}


def _addr(header: int) -> tuple[int, int]:
    return header >> 4, header & 0x03


def _valid_command(rng: np.random.Generator) -> bytes:
    pwm = rng.integers(0, 256, 4) * 256
    flags = int(rng.choice([0, 0, 0, packets.FLAG_START, packets.FLAG_STOP]))
    return packets.encode_command(pwm, int(rng.integers(0, 65536)), flags)


def robot_packets(n: int, seed: int = 0) -> list[bytes]:
    """``n`` datagrams ``[header][payload]``: random ones and mutations of well-formed ones."""
    rng = np.random.default_rng(seed)
    out: list[bytes] = []
    while len(out) < n:
        kind = rng.integers(6)
        if kind == 0:  # random bytes, random length, random address
            d = bytes(rng.integers(0, 256, int(rng.integers(0, 34)), dtype=np.uint8))
        elif kind == 1:  # a command cut or extended: never a command
            p = _valid_command(rng)
            size = int(rng.choice([0, 1, 3, 5, 6, 8, 9, 16, 30]))
            p = (p * 5)[:size]
            d = bytes([CMD_HEADER]) + p
        elif kind == 2:  # a command with flipped bytes: still 7 bytes, so a command
            p = bytearray(_valid_command(rng))
            for _ in range(int(rng.integers(1, 4))):
                p[int(rng.integers(7))] ^= 1 << int(rng.integers(8))
            d = bytes([CMD_HEADER]) + bytes(p)
        elif kind == 3:  # a command sent to another port/channel
            d = bytes([int(rng.integers(0, 256))]) + _valid_command(rng)
        elif kind == 4:  # log / TOC / param-read control packets of every length
            port, ch = [(5, 0), (5, 1), (2, 0), (2, 1), (4, 0), (15, 1), (13, 1)][rng.integers(7)]
            p = bytes([int(rng.choice([1, 2, 3, 4, 5, 6, 7, 0x0C]))])
            p += bytes(rng.integers(0, 256, int(rng.integers(0, 8)), dtype=np.uint8))
            d = bytes([(port << 4) | (3 << 2) | ch]) + p
        else:  # a well-formed command (the robot must apply exactly these)
            d = bytes([CMD_HEADER]) + _valid_command(rng)
        if d and _addr(d[0]) in EXCLUDED:
            continue
        out.append(d)
    return out


def is_command(d: bytes) -> bool:
    return len(d) == 1 + packets.COMMAND_SIZE and _addr(d[0]) == _addr(CMD_HEADER)


def _echo(sock: socket.socket, tag: int, timeout: float = 2.0) -> bool:
    payload = b"\xf7" + struct.pack("<I", tag)
    sock.send(bytes([ECHO_HEADER]) + payload)
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if not select.select([sock], [], [], 0.05)[0]:
            continue
        try:
            while True:
                if sock.recv(64) == bytes([ECHO_HEADER]) + payload:
                    return True
        except (BlockingIOError, ConnectionRefusedError):
            pass
    return False


def _last_error(log_path: str) -> str:
    with open(log_path, errors="replace") as f:
        lines = [ln.strip() for ln in f if ln.strip()]
    where = [ln for ln in lines if ln.startswith('File "') and "/sim/" in ln]
    return f"{lines[-1] if lines else '?'} at {where[-1] if where else '?'}"


def fuzz_robot(start_server, datagrams: list[bytes], echo_every: int = 100) -> dict:
    """Sends ``datagrams`` to simulated Crazyflies and checks liveness and what they applied.

    Args:
      start_server: ``f(i) -> SimServer``, a fresh server (the ``i``-th); called again after a
        crash, so the fuzz goes on and every crash is counted.
      datagrams: from :func:`robot_packets`.
      echo_every: an echo must come back after every this many datagrams.

    Returns:
      The figures (JSON-able): crashes (with the server's last error line and the window of
      datagram indices that held the culprit), applied PWM changes that no well-formed command
      asked for (must be 0), non-zero PWMs from any other source (must be 0).
    """
    allowed = {(0, 0, 0, 0)}
    n_commands, crashes, rows, t0 = 0, [], [], time.monotonic()
    server = start_server(0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect(("127.0.0.1", server.port))
    sock.setblocking(False)
    window_start = 0
    try:
        for i, d in enumerate(datagrams):
            if is_command(d):
                allowed.add(packets.decode_command(d[1:]).pwm)
                n_commands += 1
            try:
                sock.send(d)
            except (BlockingIOError, ConnectionRefusedError):
                pass
            if (i + 1) % echo_every and i + 1 < len(datagrams):
                continue
            if not _echo(sock, i):
                time.sleep(0.2)
                crashes.append(
                    dict(
                        datagrams=[window_start, i],
                        exit_code=server.proc.poll(),
                        error=_last_error(server.log.name),
                    )
                )
                server.stop()
                rows += server.rows()
                server = start_server(len(crashes))
                sock.close()
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sock.connect(("127.0.0.1", server.port))
                sock.setblocking(False)
            window_start = i + 1
        time.sleep(0.3)  # the watchdog zeroes the last command; let the record catch up
    finally:
        sock.close()
        server.stop()
        rows += server.rows()
    wall = time.monotonic() - t0
    bad = [r for r in rows if r[2] == "app" and r[1] not in allowed]
    foreign = [r for r in rows if r[2] != "app" and r[1] != (0, 0, 0, 0)]
    return dict(
        side="robot",
        datagrams=len(datagrams),
        well_formed_commands=n_commands,
        malformed=len(datagrams) - n_commands,
        applied_changes=len(rows),
        applied_not_sent=len(bad),
        applied_other_source=len(foreign),
        crashes=len(crashes),
        crash_list=crashes,
        datagrams_per_s=len(datagrams) / wall,
        first_bad=(bad or foreign or [None])[0],
    )


def host_payloads(n: int, seed: int = 0) -> list[bytes]:
    """``n`` app log payloads: random bytes, and cut/extended/flipped/NaN-carrying samples."""
    rng = np.random.default_rng(seed)
    size = struct.calcsize(packets.block_format(packets.APP_BLOCK))
    out: list[bytes] = []
    for _ in range(n):
        vals = {v.name: float(rng.normal(0, 30)) for v in packets.APP_BLOCK}
        vals["mbrl.seq"] = int(rng.integers(0, 65536))
        vals["mbrl.pwm"] = int(rng.integers(0, 2**32))
        vals["pm.vbat"] = float(rng.uniform(3.0, 4.2))
        good = bytearray(packets.encode_log_values(packets.APP_BLOCK, vals))
        kind = rng.integers(5)
        if kind == 0:
            p = bytes(rng.integers(0, 256, int(rng.integers(0, 31)), dtype=np.uint8))
        elif kind == 1:  # cut or extended
            p = bytes(good[: int(rng.integers(0, size))]) if rng.random() < 0.7 else bytes(good) * 2
        elif kind == 2:  # flipped bits
            for _ in range(int(rng.integers(1, 6))):
                good[int(rng.integers(size))] ^= 1 << int(rng.integers(8))
            p = bytes(good)
        elif kind == 3:  # a NaN / inf in one FP16 field (exponent all ones)
            at = 2 * int(rng.choice([0, 1, 2, 3, 4, 5, 6, 7, 8, 12]))
            good[at : at + 2] = struct.pack("<e", float(rng.choice([np.nan, np.inf, -np.inf])))
            p = bytes(good)
        else:
            p = bytes(good)
        out.append(p)
    return out


def fuzz_host(payloads: list[bytes]) -> dict:
    """Feeds ``payloads`` through cflib's ``unpack_log_data`` into ``decode_app_block``."""
    from cflib.crazyflie.log import LogConfig

    lc = LogConfig(name="fuzz", period_in_ms=packets.LOG_PERIOD_MS)
    for var in packets.APP_BLOCK:
        lc.add_variable(var.name, var.fetch)
    got: list[packets.StateSample] = []
    lc.data_received_cb.add_callback(
        lambda ts, data, conf: got.append(packets.decode_app_block(data, ts))
    )
    counts = {"accepted": 0, "cflib_dropped": 0, "packet_error": 0, "crash": 0, "nonfinite": 0}
    crashes: list[str] = []
    t0 = time.perf_counter()
    for p in payloads:
        n_before = len(got)
        try:
            lc.unpack_log_data(p, 0)
        except struct.error:
            counts["cflib_dropped"] += 1  # cflib's packet handler logs and drops it
            continue
        except packets.PacketError as e:
            counts["packet_error"] += 1
            assert "\n" not in str(e), str(e)
            continue
        except Exception as e:  # noqa: BLE001 - the very thing this counts
            counts["crash"] += 1
            crashes.append(f"{type(e).__name__}: {e}")
            continue
        if len(got) > n_before:
            s = got[-1]
            counts["accepted"] += 1
            if not (np.all(np.isfinite(s.state)) and np.isfinite(s.vbat)):
                counts["nonfinite"] += 1
    wall = time.perf_counter() - t0
    return dict(side="host", payloads=len(payloads), **counts, first_crash=(crashes or [None])[0],
                payloads_per_s=len(payloads) / wall)  # fmt: skip


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--side", choices=("both", "robot", "host"), default="both")
    args = ap.parse_args(argv)
    results = []
    if args.side in ("both", "host"):
        results.append(fuzz_host(host_payloads(args.n, args.seed)))
    if args.side in ("both", "robot"):
        from mbrl_jax.hardware.sim_server import SimServer

        with tempfile.TemporaryDirectory() as tmp:
            start = lambda i: SimServer(os.path.join(tmp, f"sim{i}"), max_seconds=900)
            results.append(fuzz_robot(start, robot_packets(args.n, args.seed)))
    for r in results:
        when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        r.update(cpu=cpu_model(), cpus=os.cpu_count(), load=os.getloadavg()[0], when=when)
        print(json.dumps(r, default=str))
    return results


if __name__ == "__main__":
    main()
