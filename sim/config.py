"""Every physical and sensor parameter of the simulated Crazyflie 2.x, with its source.

``SimConfig`` is a plain dataclass so hydra can instantiate it (group ``sim``, file
``conf/sim/crazyflie.yaml``); code treats it as read-only and derives everything else through the
pure helpers at the bottom (:func:`substeps`, :func:`latency_split`, :func:`validate`).

Frames: world z up; body x forward, y left, z up (Crazyflie "X" configuration, firmware
``power_distribution_quadrotor.c``). Motors M1 front-right (+x, -y), M2 back-right (-x, -y),
M3 back-left (-x, +y), M4 front-left (+x, +y); M1/M3 spin counter-clockwise seen from above (their
drag torque on the body is -z), M2/M4 clockwise (+z), matching the firmware mixer
``m1 = T - r - p - y, m2 = T - r + p + y, m3 = T + r + p - y, m4 = T + r - p + y``.

References:
  [F15] J. Förster, "System Identification of the Crazyflie 2.0 Nano Quadrocopter", ETH 2015.
  [BC] Bitcraze crazyflie-firmware (``platform_defaults_cf2.h``, ``sensfusion6.c``, ``filter.c``).
  [DM] utiasDSL drone-models / crazyflow identified parameters.
  [L19] Lambert et al., "Low-Level Control of a Quadrotor With Deep Model-Based RL", RA-L 2019.
  [IMU] InvenSense MPU-9250 datasheet (CF2.0 IMU).
"""

from __future__ import annotations

import dataclasses
import math

QUANTISATION_MODES = ("fp16", "packed10", "none")


def _inertia_default() -> tuple[float, ...]:
    # [F15] Table, kg m^2 (row-major 3x3): [[Ixx, Ixy, Ixz], [Ixy, Iyy, Iyz], [Ixz, Iyz, Izz]]
    return (
        16.571710e-6, 0.830806e-6, 0.718277e-6,
        0.830806e-6, 16.655602e-6, 1.800197e-6,
        0.718277e-6, 1.800197e-6, 29.261652e-6,
    )  # fmt: skip


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Simulated Crazyflie 2.x. Units SI unless the name says otherwise (``_deg``, ``_dps``)."""

    # --- integration -------------------------------------------------------------------------
    physics_hz: int = 500  # rigid-body substep rate; control_hz must divide it
    estimator_hz: int = 250  # [BC] complementary filter rate (ATTITUDE_UPDATE_RATE)
    gravity: float = 9.81

    # --- rigid body ---------------------------------------------------------------------------
    mass: float = 0.027  # [BC], MuJoCo Menagerie; 0.028 with decks, 0.0319 in [DM] cf2x_L250
    inertia: tuple[float, ...] = _inertia_default()  # [F15]
    rotor_xy: float = 0.0325  # rotor offset along x and y; arm 0.046 m = 0.0325 * sqrt(2) [BC]
    leg_z: float = -0.015  # contact points below the COM (motor mounts); geometry estimate
    leg_radius: float = 0.003

    # --- actuation [F15] ----------------------------------------------------------------------
    # thrust per motor F[N] = c2 u^2 + c1 u + c0 for PWM u in 0..65535 (0 -> motor stopped)
    thrust_poly: tuple[float, ...] = (2.130295e-11, 1.032633e-6, 5.484560e-4)
    rpm_poly: tuple[float, ...] = (0.04076521, 380.8359)  # omega[rad/s] = a u + b [F15]
    torque_per_thrust: float = 0.005964552  # yaw drag torque / thrust [BC] thrustToTorque
    # first-order lag of each rotor's thrust. [L19]: ~25 ms for +-5000 PWM around hover (~250 ms
    # for a full step, which a linear lag does not model); [DM] identifies 0.136 s, Bitcraze quote
    # 0->25k rpm in ~180 ms. MuJoCo's filterexact actuator carries the same state.
    motor_tau: float = 0.025
    pwm_bits: int = 8  # only the high byte of the 16-bit PWM is effective [L19]
    thrust_scale: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    thrust_scale_std: float = 0.03  # per-motor random thrust asymmetry drawn at reset (fraction)
    collision_shift: float = 0.0  # on a crash, one random motor's thrust scale shifts by this
    rotor_drag: bool = True
    rotor_drag_xy: float = 9.1785e-7  # [F15] K_aero, N s/m per (rad/s of rotor speed)
    rotor_drag_z: float = 10.311e-7

    # --- battery (1S LiPo 250 mAh) ------------------------------------------------------------
    battery_v_full: float = 4.2
    battery_v_empty: float = 3.0
    battery_v0_range: tuple[float, ...] = (3.95, 4.15)
    battery_capacity_ah: float = 0.25  # Bitcraze 250 mAh cell
    battery_r_int: float = 0.1  # ohm, internal resistance (sag under load); estimate
    battery_amps_per_newton: float = 8.0  # ~2.1 A at hover thrust (7 min on 250 mAh); estimate
    # PWM acts on motor voltage u * vbat / v_ref: [DM] thrust is a polynomial of pwm * vbat. The
    # [F15] curve is taken to hold at v_ref; hover_pwm() assumes vbat = v_ref unless told.
    thrust_ref_voltage: float = 3.85
    battery_enabled: bool = True

    # --- IMU [IMU], [BC] ----------------------------------------------------------------------
    gyro_noise_density_dps: float = 0.01  # deg/s/sqrt(Hz)
    accel_noise_density_g: float = 300e-6  # g/sqrt(Hz)
    # motor vibration noise (std at hover throttle, scaling with throttle); real Crazyflie logs
    # are far noisier than the datasheet. Estimate, not a published figure.
    gyro_vibration_dps: float = 1.0
    accel_vibration: float = 0.5  # m/s^2
    gyro_noise_growth: float = 0.0  # fractional growth of gyro noise per flight second
    gyro_range_dps: float = 2000.0  # +-2000 deg/s [BC]
    accel_range_g: float = 16.0  # +-16 g [BC]
    gyro_lpf_hz: float = 80.0  # [BC] 2-pole Butterworth (lpf2p)
    accel_lpf_hz: float = 30.0

    # --- estimator [BC] sensfusion6 Mahony ----------------------------------------------------
    estimator_kp: float = 0.4  # TWO_KP_DEF = 2 * 0.4
    estimator_ki: float = 0.001  # TWO_KI_DEF = 2 * 0.001
    estimator_init_error_deg: float = 0.0  # roll/pitch error of the estimate at reset

    # --- radio / log block --------------------------------------------------------------------
    quantisation: str = "fp16"  # 'fp16' | 'packed10' (authors' 3x10-bit packing) | 'none'
    packed10_gyro_range_dps: float = 500.0  # full scale of a 10-bit signed gyro field; estimate
    packed10_accel_range: float = 4.0 * 9.81  # m/s^2, full scale of a 10-bit accel field
    obs_latency_s: float = 0.008  # sensor sample -> host; ~3 ms radio + log period phase
    cmd_delay_s: float = 0.004  # host command -> motors
    obs_drop_prob: float = 0.02  # a dropped log packet repeats the previous observation
    cmd_drop_prob: float = 0.0  # a dropped command keeps the previous PWM

    # --- height sensor: Z-ranger v2 / Flow v2 deck, VL53L1x (sim/zranger.py) ----------------
    zrange_hz: float = 40.0  # [BC] zranger2 task period 25 ms
    zrange_noise_m: float = 0.003  # std near the floor; estimate from the VL53L1x datasheet
    zrange_noise_frac: float = 0.01  # + this fraction of the range
    zrange_max_m: float = 4.0  # VL53L1x long distance mode
    zrange_drop_prob: float = 0.02  # an invalid sample holds the last reading

    # --- optical flow: Flow v2 deck, PMW3901 (sim/flow.py) ----------------------------------
    flow_hz: float = 100.0  # [BC] flowdeck task period 10 ms
    flow_noise_px: float = 2.0  # std in raw counts: [BC] the firmware's flowStdFixed
    flow_min_height_m: float = 0.08  # the PMW3901 focuses from ~80 mm; lower reads 0 counts
    # the onboard velocity estimate (sim/velocity.py): a fresh flow frame's weight
    vel_est_gain: float = 0.1
    vel_est_z_gain: float = 0.3  # alpha of the vertical half on each height sample

    # --- room and episodes ------------------------------------------------------------------
    room_size: tuple[float, ...] = (4.0, 4.0, 3.0)
    body_radius: float = 0.05  # clearance used for wall/ceiling checks
    max_angle_deg: float = 40.0  # [L19] stop at |pitch| or |roll| > 40 deg
    max_time_s: float = 10.0  # cap on airborne time (sim.episode)
    liftoff_height: float = 0.05  # above rest height: liftoff, the flight starts counting
    liftoff_window_s: float = 1.0  # no liftoff this long after the start: ``no_liftoff``, 0 s
    init_attitude_deg: float = 1.0  # std of initial roll/pitch
    init_yaw_deg: float = 0.0  # std of initial yaw
    init_xy: float = 0.0  # std of initial horizontal position

    # --- floor contact of the fast backend (spring-damper per leg) -------------------------
    contact_stiffness: float = 400.0  # N/m per leg
    contact_damping: float = 2.5  # N s/m per leg
    contact_friction: float = 0.8


def substeps(cfg: SimConfig, control_hz: float) -> int:
    """Physics substeps per control step; raises if ``control_hz`` does not divide physics_hz."""
    n = cfg.physics_hz / control_hz
    if abs(n - round(n)) > 1e-9 or round(n) < 1:
        raise ValueError(
            f"control_hz={control_hz} must divide physics_hz={cfg.physics_hz} "
            "(use e.g. physics_hz=1500 for 75 Hz)"
        )
    return int(round(n))


def latency_split(delay_s: float, physics_hz: int, n_sub: int) -> tuple[int, int]:
    """A delay as (whole control periods, remaining substeps), rounded to the physics step."""
    total = int(round(delay_s * physics_hz))
    return total // n_sub, total % n_sub


def estimator_ratio(cfg: SimConfig) -> int:
    """Physics substeps per estimator update."""
    r = cfg.physics_hz / cfg.estimator_hz
    if abs(r - round(r)) > 1e-9 or round(r) < 1:
        raise ValueError(f"estimator_hz={cfg.estimator_hz} must divide physics_hz")
    return int(round(r))


def validate(cfg: SimConfig) -> None:
    """Raises ``ValueError`` naming the first inconsistent field."""
    if cfg.quantisation not in QUANTISATION_MODES:
        raise ValueError(f"quantisation={cfg.quantisation!r}, expected one of {QUANTISATION_MODES}")
    if len(cfg.inertia) != 9:
        raise ValueError("inertia must have 9 entries (row-major 3x3)")
    for name in ("thrust_scale",):
        if len(getattr(cfg, name)) != 4:
            raise ValueError(f"{name} must have 4 entries")
    if len(cfg.room_size) != 3:
        raise ValueError("room_size must be [x, y, z]")
    if not 0.0 <= cfg.obs_drop_prob < 1.0 or not 0.0 <= cfg.cmd_drop_prob < 1.0:
        raise ValueError("drop probabilities must be in [0, 1)")
    if cfg.motor_tau <= 0:
        raise ValueError("motor_tau must be > 0")
    if not cfg.liftoff_height > 0 or not cfg.liftoff_window_s > 0 or not cfg.max_time_s > 0:
        raise ValueError("liftoff_height, liftoff_window_s and max_time_s must be > 0")
    estimator_ratio(cfg)


def hover_thrust(cfg: SimConfig) -> float:
    """Thrust per motor (N) that holds the body's weight."""
    return cfg.mass * cfg.gravity / 4.0


def pwm_for_thrust(cfg: SimConfig, thrust: float, vbat: float | None = None) -> float:
    """Inverse of the [F15] thrust curve at battery voltage ``vbat`` (default ``v_ref``)."""
    c2, c1, c0 = cfg.thrust_poly
    u_eff = (-c1 + math.sqrt(c1 * c1 + 4.0 * c2 * (thrust - c0))) / (2.0 * c2)
    v = cfg.thrust_ref_voltage if vbat is None else vbat
    return u_eff * cfg.thrust_ref_voltage / v
