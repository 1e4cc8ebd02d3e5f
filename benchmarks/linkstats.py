"""Link figures measured through cflib: echo round trip, packets per second, loss.

The echo service of the link-control port (CRTP 15/0) answers every packet with its payload, on
a real Crazyflie as on ``sim/udp_crazyflie.py``, so these numbers compare directly with
Bitcraze's radio QA bar (p95 round trip < 8 ms, > 500 packets/s of 4 bytes, > 350 packets/s of 28
bytes, 1000 packets without loss). cflib's own 10 Hz latency ping would share the port
(``CrazyflieLink`` stops its thread at connect: it deadlocked a lost link); its callback (which
expects 9-byte payloads) is detached while measuring.
"""

from __future__ import annotations

import struct
import threading
import time
from typing import NamedTuple

import numpy as np

MARKER = 0xA7  # first payload byte of our echo packets (cflib's ping uses 0x00)
BITCRAZE_QA = {"rtt_p95_ms": 8.0, "pps_4": 500.0, "pps_28": 350.0, "loss_1000": 0.0}


class LinkFigures(NamedTuple):
    rtt_p50_ms: float
    rtt_p95_ms: float
    rtt_max_ms: float
    pps_4: float
    pps_28: float
    loss_4: float
    loss_28: float
    n: int


class _Echo:
    def __init__(self, link):
        from cflib.crtp.crtpstack import CRTPPacket, CRTPPort

        self.cf, self._pk, self._port = link.cf, CRTPPacket, CRTPPort.LINKCTRL
        self.cond = threading.Condition()
        self.got: dict[int, float] = {}

    def __enter__(self):
        self._theirs = self.cf.link_statistics.latency._ping_response
        self.cf.remove_header_callback(self._theirs, self._port, 0)
        self.cf.add_header_callback(self._cb, self._port, 0)
        return self

    def __exit__(self, *exc):
        self.cf.remove_header_callback(self._cb, self._port, 0)
        self.cf.add_header_callback(self._theirs, self._port, 0)

    def _cb(self, pk) -> None:
        data = bytes(pk.data)
        if len(data) >= 3 and data[0] == MARKER:
            (i,) = struct.unpack_from("<H", data, 1)
            with self.cond:
                self.got[i] = time.monotonic()
                self.cond.notify_all()

    def send(self, i: int, size: int) -> None:
        pk = self._pk()
        pk.set_header(self._port, 0)
        pk.data = struct.pack("<BH", MARKER, i & 0xFFFF) + bytes(max(0, size - 3))
        self.cf.send_packet(pk)


def round_trips(link, n: int = 200, size: int = 4, timeout: float = 0.1) -> np.ndarray:
    """``[n]`` sequential echo round trips in seconds (NaN where no answer within ``timeout``)."""
    rtt = np.full(n, np.nan)
    with _Echo(link) as e:
        for i in range(n):
            t = time.monotonic()
            e.send(i, size)
            with e.cond:
                e.cond.wait_for(lambda i=i: i in e.got, timeout)
            if i in e.got:
                rtt[i] = e.got[i] - t
    return rtt


def throughput(link, n: int = 1000, size: int = 28, window: int = 8, timeout: float = 0.1):
    """``(packets/s answered, loss fraction)`` of ``n`` echoes with ``window`` in flight.

    Packet ``i`` is sent once packet ``i - window`` was answered or ``timeout`` has passed since
    it was sent (then it counts as lost).
    """
    sent = np.zeros(n)
    with _Echo(link) as e:
        for i in range(n):
            j = i - window
            if j >= 0:
                with e.cond:
                    e.cond.wait_for(lambda j=j: j in e.got, sent[j] + timeout - time.monotonic())
            sent[i] = time.monotonic()
            e.send(i, size)
        with e.cond:
            e.cond.wait_for(lambda: len(e.got) >= n, timeout)
        t_end = max(e.got.values(), default=sent[0])
        received = len(e.got)
    return float(received / max(t_end - sent[0], 1e-9)), 1.0 - received / n


def measure(link, n: int = 1000) -> LinkFigures:
    """Round trips (``n // 2`` 4-byte pings), throughput and loss of ``n`` 4- and 28-byte echoes."""
    rtt = round_trips(link, max(n // 2, 10)) * 1e3
    ok = rtt[np.isfinite(rtt)] if np.isfinite(rtt).any() else np.full(1, np.nan)
    pps4, loss4 = throughput(link, n, 4)
    pps28, loss28 = throughput(link, n, 28)
    return LinkFigures(
        float(np.percentile(ok, 50)),
        float(np.percentile(ok, 95)),
        float(ok.max()),
        pps4,
        pps28,
        loss4,
        loss28,
        n,
    )
