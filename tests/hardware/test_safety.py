"""Safety checks and the guardian thread, without a link."""

import os
import signal
import threading
import time

import numpy as np

from mbrl_jax.hardware.safety import Guardian, StateMonitor, StopReason, check_action
from sim import packets


def test_check_action():
    a, stop = check_action([30000, 70000 - 5000, 100, 50000], 1000, 60000)
    assert stop is None
    np.testing.assert_array_equal(a, [30000, 60000, 1000, 50000])
    for bad, reason in (
        ([np.nan, 0, 0, 0], StopReason.NAN_ACTION),
        ([np.inf, 0, 0, 0], StopReason.NAN_ACTION),
        ([1e6, 0, 0, 0], StopReason.ACTION_RANGE),
        ([-1, 0, 0, 0], StopReason.ACTION_RANGE),
        ([1, 2, 3], StopReason.ACTION_RANGE),
    ):
        a, stop = check_action(bad, 0, 60000)
        assert stop.reason is reason and not a.any()


def _sample(roll=0.0, pitch=0.0, vbat=4.0, t=0.0):
    state = np.zeros(9, np.float32)
    state[3:5] = roll, pitch
    return packets.StateSample(state, vbat, 1, np.zeros(4, np.float32), 0, t)


def test_state_monitor():
    m = StateMonitor(40.0, 3.1, 3, 0.1)
    assert m.check(_sample(t=1.0), 1, 1.05) is None
    assert m.check(_sample(t=1.0), 1, 1.2).reason is StopReason.STALE_STATE
    assert m.check(None, 0, 1.0).reason is StopReason.STALE_STATE
    assert m.check(_sample(roll=-40.5, t=1.0), 2, 1.0).reason is StopReason.ANGLE_LIMIT
    assert m.check(_sample(pitch=41, t=1.0), 3, 1.0).reason is StopReason.ANGLE_LIMIT
    assert m.check(_sample(t=1.0), 3, 1.0, lost="gone").reason is StopReason.LINK_LOST
    # the ceiling: off by default; on, a reading above it stops and NaN (no deck) never does
    high = _sample(t=1.0)._replace(zrange=2.5)
    assert m.check(high, 4, 1.0) is None
    ceiling = StateMonitor(40.0, 3.1, 3, 0.1, max_height_m=2.0)
    assert ceiling.check(high, 4, 1.0).reason is StopReason.HEIGHT_LIMIT
    assert ceiling.check(_sample(t=1.0)._replace(zrange=1.9), 5, 1.0) is None
    assert ceiling.check(_sample(t=1.0), 6, 1.0) is None  # zrange NaN
    # battery: 3 consecutive new samples below the limit; repeats of one sample count once
    for c in (10, 10, 10, 11):
        assert m.check(_sample(vbat=3.0, t=1.0), c, 1.0) is None
    assert m.check(_sample(vbat=3.0, t=1.0), 12, 1.0).reason is StopReason.LOW_BATTERY


def test_guardian_watchdog_fires_when_not_petted():
    fired = []
    with Guardian(lambda s: fired.append((time.monotonic(), s)), watchdog_s=0.05) as g:
        g.pet()
        t = time.monotonic()
        time.sleep(0.15)
    assert fired and fired[0][1].reason is StopReason.MISSED_DEADLINES
    assert fired[0][0] - t < 0.05 + 0.03


def test_guardian_stops_on_sigterm_while_main_thread_is_busy():
    fired = []
    with Guardian(lambda s: fired.append(time.monotonic()), watchdog_s=None) as g:
        t_sig = []

        def send():
            time.sleep(0.05)
            t_sig.append(time.monotonic())
            os.kill(os.getpid(), signal.SIGTERM)

        threading.Thread(target=send).start()
        # a long C call in the main thread (~0.3-0.7 s here): Python handlers cannot run until
        # it returns, the guardian's wakeup-fd thread does
        np.linalg.svd(np.random.default_rng(0).standard_normal((1200, 1200)))
        t_busy_end = time.monotonic()
        time.sleep(0.05)
    assert g.signal_received == signal.SIGTERM
    assert fired, "the guardian never stopped the motors"
    # stopped while the main thread was still busy, not when its handler could finally run; the
    # latency bound is loose for a loaded 2-core CI box (typically 1-5 ms, 38 ms seen under load)
    assert fired[0] < t_busy_end, "motors stopped only after the main thread's C call returned"
    assert fired[0] - t_sig[0] < 0.15
