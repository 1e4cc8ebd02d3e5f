"""The simulated Crazyflie as stock firmware that needs arming: cflib connects, the app mode is
refused with a clear message, motors stay off until armed, and ``motor_power_param`` mode flies."""

import pytest

from mbrl_jax.hardware import flightlog
from mbrl_jax.hardware.link import CrazyflieLink, LinkError
from mbrl_jax.hardware.pd import AttitudePD
from mbrl_jax.hardware.safety import StopReason
from mbrl_jax.hardware.session import run_flights
from tests.hardware.conftest import SimServer, make_cfg, zero_since

PERIOD = 1 / 50.0
SLACK = 0.010


@pytest.fixture(scope="module")
def stock(tmp_path_factory):
    server = SimServer(str(tmp_path_factory.mktemp("stock")), "--no-app", "--needs-arming")
    yield server
    server.stop()


def test_app_mode_needs_the_firmware_app(stock, tmp_path):
    cfg = make_cfg(stock, tmp_path)
    with pytest.raises(LinkError, match="no mbrl app"):
        CrazyflieLink(cfg.uri, "app").open()


def test_motors_stay_off_until_armed(stock, tmp_path):
    cfg = make_cfg(stock, tmp_path, command_mode="motor_power_param", arm="never")
    with CrazyflieLink(cfg.uri, cfg.command_mode, cfg.arm) as link:
        assert not link.cf.supervisor.is_armed
        link.begin_flight()
        for seq in range(20):
            link.send_pwm([30000] * 4, seq)
        link.stop()
    assert all(pwm == (0, 0, 0, 0) for _, pwm, _ in stock.rows())


def test_motor_power_param_flight(stock, tmp_path):
    cfg = make_cfg(stock, tmp_path, command_mode="motor_power_param", max_flight_s=1.5)
    (result,) = run_flights(cfg, AttitudePD(cfg.equilibrium_pwm), 1)
    assert result.reason is StopReason.COMPLETED, result.message
    rows = stock.rows()
    assert any(cause == "motorPowerSet" and min(p) > 30000 for _, p, cause in rows)
    assert zero_since(rows, result.t_trigger) - result.t_trigger < PERIOD + SLACK
    fl = flightlog.read_flight(result.journal)
    assert (fl.steps["echo"] == -1).all()  # stock firmware echoes no id
    # pairing by the logged PWMs still yields training rows
    assert len(flightlog.flight_to_dataset(fl)) > 0.5 * len(fl.steps["step"])
