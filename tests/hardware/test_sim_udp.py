"""The simulated Crazyflie as stock firmware that needs arming (no mbrl app): cflib connects, the
app mode is refused with a clear message, and ``motor_power_param`` mode flies, with the safety
cases of ``test_flight.py``. The stock firmware's ``motorPowerSet`` override sits below the
supervisor (crazyflie-firmware 2026.08 ``src/drivers/src/motors.c:709-712``: ``motorsSetRatio``
substitutes the parameters for any ratio, the zeros of ``motorsStop`` included), so on this path
only the host's own zero writes stop the motors: arming, the emergency stop and a lost link do
not (see ``firmware/README.md``)."""

import time

import pytest

from mbrl_jax.hardware import flightlog
from mbrl_jax.hardware.link import CrazyflieLink, LinkError
from mbrl_jax.hardware.pd import AttitudePD
from mbrl_jax.hardware.safety import StopReason
from mbrl_jax.hardware.session import run_flights
from mbrl_jax.hardware.sim_server import FaultyController, first_zero, injected_at
from tests.hardware.conftest import SimServer, make_cfg, open_link, set_faults, zero_since

PERIOD = 1 / 50.0
# test_flight.py allows 15 ms of scheduling; this path's stop is four parameter writes the robot
# applies one by one (the motors are at zero after the fourth): under load that took up to 61 ms
# at p99 (benchmarks/safety_latency.py --command-latency, firmware/README.md), so its bound
# carries a larger allowance
STOCK_SLACK = 0.05


@pytest.fixture(scope="module")
def stock(tmp_path_factory):
    server = SimServer(str(tmp_path_factory.mktemp("stock")), "--no-app", "--needs-arming")
    yield server
    server.stop()


def test_app_mode_needs_the_firmware_app(stock, tmp_path):
    cfg = make_cfg(stock, tmp_path)
    with pytest.raises(LinkError, match="no mbrl app"):
        CrazyflieLink(cfg.uri, "app").open()


def test_motor_power_set_spins_the_motors_even_disarmed(stock, tmp_path):
    cfg = make_cfg(stock, tmp_path, command_mode="motor_power_param", arm="never")
    t0 = time.monotonic()
    with CrazyflieLink(cfg.uri, cfg.command_mode, cfg.arm) as link:
        assert not link.cf.supervisor.is_armed
        link.begin_flight()
        for seq in range(20):
            link.send_pwm([30000] * 4, seq)
            time.sleep(0.01)
        time.sleep(0.05)
        link.stop()
        time.sleep(0.1)
    rows = [r for r in stock.rows() if r[0] >= t0]
    assert any(p == (30000,) * 4 and c == "motorPowerSet" for _, p, c in rows)
    assert rows[-1][1] == (0, 0, 0, 0)  # the host's zero writes and enable = 0


def test_motor_power_param_flight(stock, tmp_path):
    cfg = make_cfg(stock, tmp_path, command_mode="motor_power_param", max_flight_s=1.5)
    (result,) = run_flights(cfg, AttitudePD(cfg.equilibrium_pwm), 1)
    assert result.reason is StopReason.COMPLETED, result.message
    rows = stock.rows()
    assert any(cause == "motorPowerSet" and min(p) > 30000 for _, p, cause in rows)
    assert zero_since(rows, result.t_trigger) - result.t_trigger < PERIOD + STOCK_SLACK
    fl = flightlog.read_flight(result.journal)
    assert (fl.steps["echo"] == -1).all()  # stock firmware echoes no id
    # pairing by the logged PWMs still yields training rows
    assert len(flightlog.flight_to_dataset(fl)) > 0.5 * len(fl.steps["step"])


def _fly_stock(stock, tmp_path, controller=None, faults=None, **overrides):
    # arm="never": the previous fault flight's emergency stop left the supervisor locked (a real
    # Crazyflie then needs a reboot), and motorPowerSet spins the motors regardless
    cfg = make_cfg(stock, tmp_path, command_mode="motor_power_param", arm="never", **overrides)
    link = open_link(cfg)
    try:
        set_faults(link, **(faults or {}))
        ctrl = controller or AttitudePD(cfg.equilibrium_pwm)
        (result,) = run_flights(cfg, ctrl, 1, link=link, verbose=False)
    finally:
        link.close()
    return cfg, result


@pytest.mark.parametrize(
    "mode, reason", [("exception", StopReason.EXCEPTION), ("nan", StopReason.NAN_ACTION)]
)
def test_stock_path_host_faults_stop_within_one_period_of_the_fault(stock, tmp_path, mode, reason):
    ctrl = FaultyController(mode, at=20)
    _, result = _fly_stock(stock, tmp_path, ctrl)
    assert result.reason is reason, result.message
    t_zero, cause = first_zero(stock.rows_settled(ctrl.t_inject), ctrl.t_inject)
    # four zero writes: the motors are at zero when the last one is applied
    assert cause == "motorPowerSet", cause
    assert t_zero - ctrl.t_inject < PERIOD + STOCK_SLACK, (t_zero, ctrl.t_inject)


def test_stock_path_log_stop_stops_within_the_link_timeout(stock, tmp_path):
    cfg, result = _fly_stock(stock, tmp_path, faults={"logStopAt": 500})
    assert result.reason is StopReason.STALE_STATE, result.message
    rows = stock.rows()
    t_inject = injected_at(rows, "log_stop", after=result.t_stop - result.duration_s)
    t_zero, _ = first_zero(rows, t_inject)
    assert t_zero - t_inject < cfg.link_timeout_s + PERIOD + STOCK_SLACK


def test_stock_path_link_drop_leaves_the_motors_running(stock, tmp_path):
    # no watchdog on motorPowerSet, and the emergency stop would not stop it either: when the
    # link drops, the last PWMs stay applied until the host's zero writes get through again
    _, result = _fly_stock(stock, tmp_path, faults={"linkDropAt": 500, "linkDropFor": 800})
    assert result.reason is StopReason.STALE_STATE, result.message
    rows = stock.rows()
    t_inject = injected_at(rows, "link_drop", after=result.t_stop - result.duration_s)
    time.sleep(max(0.0, t_inject + 0.8 - time.monotonic()) + 0.1)
    t_zero, _ = first_zero(stock.rows(), t_inject)
    assert t_zero - t_inject > 0.8, "motors stopped during the drop: nothing on this path can"
