"""Typed configuration of a hardware (or simulated-hardware) flight, for hydra's ConfigStore.

``conf/hardware/crazyflie.yaml`` (a real Crazyflie over a Crazyradio) and
``conf/hardware/sim_udp.yaml`` (the simulated Crazyflie of ``sim/udp_crazyflie.py``) hold the
same fields; the vehicle's facts among them (``equilibrium_pwm``, ``sigma``, ``pwm_min``,
``pwm_max``, ``angle_limit_deg``) interpolate the root ``vehicle`` node
(:class:`mbrl_jax.config.VehicleConfig`, ``conf/vehicle/``) and ``control_hz`` is
``${control.hz}``. The defaults here (the authors' robot, as ``conf/vehicle/crazyflie.yaml``)
serve configs built in code. :func:`validate` checks a config before a flight; nothing writes
into it later.
"""

from __future__ import annotations

import dataclasses
import math

# The authors' equilibrium PWMs for their robot (natolambert/dynamicslearn); they drift with
# hardware (> 10% after a collision, paper appendix), so measure yours.
AUTHORS_EQUILIBRIUM_PWM = (36334.0, 36847.0, 39682.0, 33483.0)


@dataclasses.dataclass(frozen=True)
class HardwareConfig:
    """Link, loop and safety settings of hardware flights.

    Attributes:
      uri: cflib URI: ``radio://0/80/2M/E7E7E7E7E7``, ``usb://0``, ``udp://127.0.0.1:19850``.
      command_mode: ``app`` (the project's 7-byte packet to ``firmware/mbrl_app``) or
        ``motor_power_param`` (stock firmware, the ``motorPowerSet`` params; 4 writes a step).
      arm: ``auto`` (arm if the supervisor says the platform can be armed and is not armed),
        ``always`` or ``never``.
      equilibrium_pwm: ``[4]`` hover PWMs m1..m4, the reference of the takeoff and the centre
        of the random-action box (``vehicle.equilibrium_pwm``).
      sigma: half-width of the random-action box around ``equilibrium_pwm`` (PWM units;
        ``vehicle.sigma``).
      pwm_min / pwm_max: the range the vehicle accepts: every command is clamped to it during
        flight (``vehicle.pwm_min/pwm_max``; the planner's search range is its own).
      control_hz: control rate, 25..100 Hz (``control.hz``).
      max_flight_s: a flight ends (motors off) after this long airborne (from liftoff).
      liftoff_height: liftoff is the body this far above its resting height (m), as in the
        simulator (:mod:`sim.episode`); estimated by :mod:`mbrl_jax.hardware.airborne`.
      liftoff_window_s: a flight that has not lifted off this long after its start stops
        (``NO_LIFTOFF``, 0 s of flight). The takeoff (ramp, optional attitude feedback) is the
        root ``takeoff`` node.
      angle_limit_deg: stop when ``|roll|`` or ``|pitch|`` exceeds it (paper: 40 deg;
        ``vehicle.angle_limit_deg``).
      max_height_m: with the height channel on, stop (a fault: motors off) when ``range.zrange``
        reads above this (m; 0: off). The random-action flights are held only in attitude and
        can climb 1.4-2.9 m (90th percentile of the simulated ones with
        ``explore.collective=5000``): the room's ceiling. No height deck: no ceiling.
      link_timeout_s: stop when the newest log sample is older than this, or the link is lost.
      first_reading_s: before the first step of a flight whose controller observes extra
        channels (the height, the battery), wait at most this long for the link's first valid
        reading of each (a deck's first height comes ~10 ms after the link opens, the battery
        of ``motor_power_param`` mode up to 100 ms after); none by then: ``STALE_STATE``,
        before any command.
      max_frozen_samples: stop after this many consecutive bit-identical samples (0: off).
      max_missed_deadlines: stop after this many consecutive missed control deadlines.
      low_battery_v: stop when ``low_battery_samples`` consecutive samples are below this.
      low_battery_samples: debounce of the battery check (the voltage sags under load).
      pair_wait_frac: at each step wait up to this fraction of a period for a log sample that
        echoes the previous command's id (0 disables; ``motor_power_param`` mode never waits).
      flush_interval_s: the flight log is fsynced at least this often (records reach the OS
        on every step); must be <= 0.1 s.
      log_dir: directory of flight logs (``flight_XXXX.mbrlog`` journals + ``.npz`` exports).
      connect_timeout_s: opening the link (TOC download included) fails after this long.
      estop_on_fault: also send the supervisor's emergency stop on a safety fault (a real
        Crazyflie then needs a reboot or crash-recovery before it flies again).
      reset_param: a parameter written to 1 before each flight to reset the simulated
        Crazyflie (``sim.reset``); empty for a real robot.
      toc_cache_dir: cflib TOC cache directory (empty: no cache).
      height_sensor: the height channel (``range.zrange`` of a Z-ranger v2 or Flow v2 deck,
        found by the firmware params ``deck.bcZRanger2`` / ``deck.bcFlow2``): ``auto`` (logged
        and used for liftoff and landing when the deck is there, IMU-only otherwise),
        ``required`` (no deck: the link refuses to open, before arming) or ``off``.
    """

    uri: str = "radio://0/80/2M/E7E7E7E7E7"
    command_mode: str = "app"
    arm: str = "auto"
    equilibrium_pwm: tuple[float, float, float, float] = AUTHORS_EQUILIBRIUM_PWM
    sigma: float = 5000.0
    pwm_min: float = 0.0
    pwm_max: float = 60000.0
    control_hz: float = 50.0
    max_flight_s: float = 6.0
    liftoff_height: float = 0.05
    liftoff_window_s: float = 1.0
    angle_limit_deg: float = 40.0
    max_height_m: float = 2.0
    link_timeout_s: float = 0.1
    first_reading_s: float = 1.0
    max_frozen_samples: int = 10
    max_missed_deadlines: int = 5
    low_battery_v: float = 3.1
    low_battery_samples: int = 5
    pair_wait_frac: float = 0.5
    flush_interval_s: float = 0.1
    log_dir: str = "flight_logs"
    connect_timeout_s: float = 20.0
    estop_on_fault: bool = True
    reset_param: str = ""
    toc_cache_dir: str = ""
    height_sensor: str = "auto"


COMMAND_MODES = ("app", "motor_power_param")
ARM_MODES = ("auto", "always", "never")
HEIGHT_SENSOR_MODES = ("auto", "required", "off")


def validate(cfg: HardwareConfig) -> HardwareConfig:
    """Returns ``cfg`` if every field is in range, else raises ``ValueError`` naming the field."""
    if cfg.uri.split("://")[0] not in ("radio", "usb", "udp", "tcp") or "://" not in cfg.uri:
        raise ValueError(
            f"hardware.uri: '{cfg.uri}' is not a radio://, usb://, udp:// or tcp:// URI"
        )
    if cfg.command_mode not in COMMAND_MODES:
        raise ValueError(f"hardware.command_mode: '{cfg.command_mode}', known: {COMMAND_MODES}")
    if cfg.arm not in ARM_MODES:
        raise ValueError(f"hardware.arm: '{cfg.arm}', known: {ARM_MODES}")
    if cfg.height_sensor not in HEIGHT_SENSOR_MODES:
        raise ValueError(
            f"hardware.height_sensor: '{cfg.height_sensor}', known: {HEIGHT_SENSOR_MODES}"
        )
    if len(cfg.equilibrium_pwm) != 4:
        raise ValueError(f"hardware.equilibrium_pwm: needs 4 values, got {cfg.equilibrium_pwm}")
    if not 0 <= cfg.pwm_min < cfg.pwm_max <= 65535:
        raise ValueError(
            f"hardware.pwm_min/pwm_max: need 0 <= {cfg.pwm_min} < {cfg.pwm_max} <= 65535"
        )
    if not 25 <= cfg.control_hz <= 100:
        raise ValueError(f"hardware.control_hz: {cfg.control_hz} outside 25..100 Hz")
    if not 0 < cfg.flush_interval_s <= 0.1:
        raise ValueError(f"hardware.flush_interval_s: {cfg.flush_interval_s} must be in (0, 0.1]")
    for name in ("link_timeout_s", "max_flight_s", "connect_timeout_s", "angle_limit_deg",
                 "liftoff_height", "liftoff_window_s", "first_reading_s"):  # fmt: skip
        v = getattr(cfg, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"hardware.{name}: {v} must be > 0")
    if not (math.isfinite(cfg.max_height_m) and cfg.max_height_m >= 0):
        raise ValueError(f"hardware.max_height_m: {cfg.max_height_m} must be >= 0 (0: off)")
    if cfg.max_missed_deadlines < 1 or cfg.low_battery_samples < 1:
        raise ValueError("hardware.max_missed_deadlines and low_battery_samples must be >= 1")
    if not 0 <= cfg.pair_wait_frac < 1:
        raise ValueError(f"hardware.pair_wait_frac: {cfg.pair_wait_frac} outside [0, 1)")
    return cfg
