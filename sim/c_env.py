"""The C backend: one Crazyflie flown by MuJoCo's C engine in (faster than) real time.

Built for the UDP simulated Crazyflie (``sim/udp_crazyflie.py``) and CPU users. Time-driven, not
step-driven: the host sets PWMs whenever it likes and advances physics by any duration.

Physics is ``mj_step`` on the MJCF of :mod:`sim.mujoco_model`: each rotor is a MuJoCo actuator
whose state is its thrust (``dyntype="filterexact"``, time constant ``motor_tau``), with gear
``(0, 0, 1, 0, 0, ±thrustToTorque)`` at its site, so thrust and yaw torque stay inside the engine.
Around it, per physics substep, Python applies what the engine cannot: the command delay, the
8-bit PWM and battery-dependent thrust target (``ctrl``), the battery, and rotor drag
(``xfrc_applied``). The IMU, low-pass filters and complementary filter are the fast backend's own
functions (:class:`sim.sensors.SensorModel`), run jitted over the recorded substeps in chunks of
at most ``CHUNK`` (each flush runs the shortest length of :data:`CHUNK_SIZES` that holds its
substeps, one packed array in and out; :meth:`CrazyflieC.warmup` compiles them all). The host
work per substep is scalar Python, not numpy on ``[4]`` arrays. Observations keep per-substep
history so ``observe()`` returns the sample from ``obs_latency_s`` ago, quantised, and repeats the
previous one with ``obs_drop_prob``.

Usage::

    cf = CrazyflieC(SimConfig(), seed=0)
    cf.reset()
    while not cf.done:
        obs, vbat = cf.observe()
        cf.set_pwm(policy(obs))
        cf.advance(0.02)
"""

from __future__ import annotations

import collections
import functools
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from sim import constants
from sim import dynamics as dyn
from sim.config import SimConfig, validate
from sim.episode import check_termination, rest_height
from sim.flow import flow_counts, frame_due
from sim.mujoco_model import load_model
from sim.pwm import quantize
from sim.sensors import SensorModel
from sim.velocity import velocity_step
from sim.zranger import sample_due, zrange_at_rest, zrange_step_np

CHUNK = 32  # substeps of IMU samples processed per jitted call, at most
# a flush of n substeps runs the smallest of these lengths >= n (one compile each, on first use):
# the call costs ~60 us plus ~5 us a substep on a 2-core CPU, padded ones included
CHUNK_SIZES = (8, 16, CHUNK)


class CrazyflieC:
    """A single simulated Crazyflie 2.x on MuJoCo's C engine.

    Attributes (read-only): ``time`` (s since reset), ``done``, ``reason`` (index into
    ``constants.REASONS``), ``applied_pwm`` [4], ``model``/``data`` (MuJoCo), ``cfg``.
    """

    def __init__(self, cfg: SimConfig | None = None, seed: int = 0):
        self.cfg = cfg = SimConfig() if cfg is None else cfg
        validate(cfg)
        self.model = load_model(cfg)
        self.data = mujoco.MjData(self.model)
        self.ids = constants.resolve_ids(self.model)
        self._p = dyn.make_params(cfg)
        self._sensors = SensorModel(cfg)
        self._h = 1.0 / cfg.physics_hz
        self._lat = int(round(cfg.obs_latency_s * cfg.physics_hz))
        self._delay = int(round(cfg.cmd_delay_s * cfg.physics_hz))
        self._key = jax.random.key(seed)
        # per-substep host work in Python floats: numpy costs ~1 us a call on [4]-arrays
        self._dv = (cfg.battery_v_full - cfg.battery_v_empty) / (cfg.battery_capacity_ah * 3600.0)
        self._drag = tuple(float(x) for x in self._p.rotor_drag)
        self._process = _chunk_processor(cfg)
        self._reset_fn = jax.jit(self._sample_reset)
        self._terminate_fn = None  # built on the first physics-only advance
        self._zrng = np.random.default_rng(seed)  # the height sensor's noise and dropouts
        self._frng = np.random.default_rng([seed, 1])  # the optical flow's noise
        self.reset()

    def warmup(self) -> None:
        """Compiles the sensor chunk for every length in :data:`CHUNK_SIZES` (~0.7 s each on a
        2-core CPU; otherwise each compiles at its first use, a stall a real-time loop notices).
        Instances with equal configs share the compiled chunks."""
        scalars = np.zeros(11, np.float32)
        for size in CHUNK_SIZES:
            x = np.zeros((size, 16), np.float32)
            jax.block_until_ready(self._process(self._sens, self._noise_key, x, scalars, 0, 0))

    # ---------------------------------------------------------------------------------- setup
    def _sample_reset(self, key):
        from sim.fast_env import initial_pose

        cfg = self.cfg
        k_pose, k_bat, k_scale, k_est, k_next = jax.random.split(key, 5)
        pos, quat = initial_pose(k_pose, cfg)
        err = cfg.estimator_init_error_deg * jnp.pi / 180 * jax.random.normal(k_est, (3,))
        q_est = dyn.quat_mul(quat, dyn.quat_from_euler(err * jnp.array([1.0, 1.0, 0.0])))
        lo, hi = cfg.battery_v0_range
        v_oc = jax.random.uniform(k_bat, (), minval=lo, maxval=hi)
        scale = jnp.asarray(cfg.thrust_scale) * (
            1.0 + cfg.thrust_scale_std * jax.random.normal(k_scale, (4,))
        )
        return pos, quat, self._sensors.init(quat, q_est), v_oc, scale, k_next

    def reset(self) -> None:
        """New flight on the floor: random attitude, battery and motor asymmetry; motors off."""
        self._key, k = jax.random.split(self._key)
        pos, quat, sens, v_oc, scale, self._noise_key = self._reset_fn(k)
        self.set_body(np.asarray(pos), np.asarray(quat))
        self._sens = sens
        self._v_oc = float(v_oc)
        self._scale = np.asarray(scale, np.float64)
        self._scale_l = self._scale.tolist()
        self._step_i = 0
        self._u = np.zeros(4)
        self._ul = [0.0] * 4
        self._pending: collections.deque = collections.deque()
        self.applied_pwm = np.zeros(4)
        self.done, self.reason, self._airborne, self._t_liftoff = (
            False,
            constants.RUNNING,
            False,
            0.0,
        )
        self._buf = _Samples()
        first = np.asarray(self._sensors.quantise_obs(self._sensors.read_obs(sens)))
        self._hist = collections.deque([(first, self._vbat_loaded())], maxlen=self._lat + 1)
        self._last_obs = (first, _quantise_vbat(self._v_oc))
        self._drop_u = 1.0
        self._zrange = zrange_at_rest(self.cfg)
        self._flow = np.zeros(2, np.float32)
        self._vel_est = np.zeros(3, np.float32)
        self._z_est = np.float32(zrange_at_rest(self.cfg))

    def set_body(self, pos, quat, vel=(0, 0, 0), omega=(0, 0, 0), thrust=None) -> None:
        """Puts the body at a pose (world pos, ``[w,x,y,z]``, world vel, body rates, rotor N)."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        a, v = self.ids.root_qpos, self.ids.root_qvel
        d.qpos[a : a + 3], d.qpos[a + 3 : a + 7] = pos, quat
        d.qvel[v : v + 3], d.qvel[v + 3 : v + 6] = vel, omega
        d.act[:] = 0.0 if thrust is None else np.broadcast_to(thrust, (4,))
        self._airborne = bool(np.asarray(pos)[2] >= rest_height(self.cfg) + self.cfg.liftoff_height)
        self._t_liftoff = self.time if self._airborne else 0.0
        mujoco.mj_forward(m, d)

    # -------------------------------------------------------------------------------- control
    def set_pwm(self, pwm) -> None:
        """Commands PWMs ``[4]`` (0..65535; low byte dropped); they apply after ``cmd_delay_s``."""
        u = quantize(np.asarray(pwm, np.float64), step=self._p.pwm_step)
        self._pending.append((self._step_i + self._delay, u))

    def kill_motors(self) -> None:
        """Emergency stop: PWMs 0 now, pending commands dropped."""
        self._pending.clear()
        self._u = np.zeros(4)
        self._ul = [0.0] * 4
        self.applied_pwm = self._u

    # -------------------------------------------------------------------------------- physics
    def advance(self, seconds: float, sensors: bool = True) -> None:
        """Runs physics for ``seconds`` (rounded to substeps). No-op once ``done``.

        ``sensors=False`` skips every sensor and runs ``mj_step(m, d, n)`` between command
        changes (battery and drag held per segment): the physics-only fast path for benchmarks.
        Physics, the battery's charge and the termination rules advance; the readings do not:
        :meth:`observe` (IMU, battery reading), :attr:`zrange`, :attr:`flow` and :attr:`vel_est`
        keep the values of the last advance that ran the sensors, and no sensor noise is drawn,
        so the readings of a call never mix two times. The next ``sensors=True`` call resumes
        them from the pose at its start (a height sample completing in it reads that pose, not a
        skipped one).
        """
        n = int(round(seconds * self.cfg.physics_hz))
        if self.done or n <= 0:
            return
        a = self.ids.root_qpos  # cos(tilt) from qpos: xmat lags one substep after mj_step
        t0, z0 = self.time, float(self.data.qpos[a + 2])
        pose0 = self._flow_pose() if sensors else None
        q_est0 = np.asarray(self._sens.q_est, np.float64) if sensors else None
        qx, qy = float(self.data.qpos[a + 4]), float(self.data.qpos[a + 5])
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        if not sensors:
            self._advance_physics_only(n)
        else:
            for _ in range(n):
                self._substep()
                if len(self._buf) == CHUNK:
                    self._flush()
            self._flush()
        if sensors:
            air, t_lift, reason = self._term_out  # computed with the last chunk
        else:
            air, t_lift, reason = self._terminate()
        self._airborne, self._t_liftoff, self.reason = bool(air), float(t_lift), int(reason)
        self.done = self.reason != constants.RUNNING
        if sensors:  # the height sensor: a sample completing in (t0, t] reads the pose at t0
            # (skipped with the IMU when sensors=False: the reading holds, see the docstring)
            z, u = self._zrng.standard_normal(), self._zrng.uniform()
            self._zrange = zrange_step_np(self._zrange, z0, r22, t0, self.time, z, u, self.cfg)
            noise = self._frng.standard_normal(2)
            fresh = bool(frame_due(t0, self.time, self.cfg, xp=np))
            if fresh:  # the optical flow, same rule
                self._flow = flow_counts(*pose0, noise, self.cfg, xp=np)
            sens = self._sens  # the onboard velocity estimate on the readings just taken
            fresh_z = bool(sample_due(t0, self.time, self.cfg, xp=np))
            self._vel_est, self._z_est = velocity_step(
                self._vel_est, self._z_est, q_est0, np.asarray(sens.q_est, np.float64),
                np.asarray(sens.acc, np.float64), np.asarray(sens.gyro, np.float64),
                self._zrange, self._flow, fresh, fresh_z, self.time - t0, self.cfg, xp=np,
            )  # fmt: skip

    def _flow_pose(self):
        """``(z, world vel, quat, body rates)`` now, as :func:`sim.flow.flow_counts` takes them."""
        a, v = self.ids.root_qpos, self.ids.root_qvel
        q, qv = self.data.qpos, self.data.qvel
        return (
            float(q[a + 2]),
            qv[v : v + 3].copy(),
            q[a + 3 : a + 7].copy(),
            qv[v + 3 : v + 6].copy(),
        )

    @property
    def flow(self) -> np.ndarray:
        """``[2]`` the optical-flow reading now (counts a frame, :mod:`sim.flow`): the last frame
        completed, read at the start of the :meth:`advance` it completes in; held through an
        ``advance(..., sensors=False)``."""
        return self._flow.copy()

    @property
    def vel_est(self) -> np.ndarray:
        """``[3]`` the onboard velocity estimate now (m/s, heading frame, z up;
        :mod:`sim.velocity`), updated by every :meth:`advance` that runs the sensors."""
        return self._vel_est.copy()

    @property
    def zrange(self) -> float:
        """The height sensor's reading now (m, whole mm; :mod:`sim.zranger`): a new sample every
        ``1 / zrange_hz``, taken at the start of the :meth:`advance` it completes in; held, like
        :meth:`observe`, through an ``advance(..., sensors=False)``."""
        return self._zrange

    def _terminate(self) -> tuple[bool, float, int]:
        """:func:`sim.episode.check_termination` of the current pose, for the physics-only path
        (jitted for this config on first use: one dispatch per ``advance``)."""
        if self._terminate_fn is None:
            self._terminate_fn = jax.jit(functools.partial(check_termination, cfg=self.cfg))
        pos, quat = self._pose()
        f32 = jnp.float32
        out = self._terminate_fn(
            jnp.asarray(pos, f32), jnp.asarray(quat, f32), jnp.asarray(self._airborne),
            f32(self._t_liftoff), f32(self.time),
        )  # fmt: skip
        return bool(out[0]), float(out[1]), int(out[2])

    def _pose(self):
        a = self.ids.root_qpos
        return self.data.qpos[a : a + 3].copy(), self.data.qpos[a + 3 : a + 7].copy()

    def _apply_pending(self):
        due = self._pending and self._pending[0][0] <= self._step_i
        while self._pending and self._pending[0][0] <= self._step_i:
            self._u = self._pending.popleft()[1]
        if due:
            self._ul = self._u.tolist()
        self.applied_pwm = self._u

    def _vbat_loaded(self) -> float:
        if not self.cfg.battery_enabled:
            return self._v_oc
        current = self.cfg.battery_amps_per_newton * float(np.sum(self.data.act))
        return self._v_oc - self.cfg.battery_r_int * current

    def _actuate(self, steps: int) -> tuple[float, float]:
        """Sets ctrl, rotor drag and the battery for the next ``steps`` substeps.

        Returns ``(loaded battery volts, total rotor thrust N)``. Scalar Python on purpose (the
        same float64 arithmetic as numpy on ``[4]`` arrays, a tenth of the time)."""
        cfg, p, d = self.cfg, self._p, self.data
        thrust = d.act.tolist()
        total = thrust[0] + thrust[1] + thrust[2] + thrust[3]
        if cfg.battery_enabled:
            current = cfg.battery_amps_per_newton * total
            self._v_oc -= self._dv * current * self._h * steps
            vbat = self._v_oc - cfg.battery_r_int * current
        else:
            vbat = self._v_oc
        c2, c1, c0 = p.thrust_poly
        r = vbat / p.v_ref
        ctrl = [0.0] * 4
        for i, u in enumerate(self._ul):
            if u > 0:
                ue = u * r
                ctrl[i] = ((c2 * ue + c1) * ue + c0) * self._scale_l[i]
        d.ctrl[:] = ctrl
        if cfg.rotor_drag:
            m = d.xmat[self.ids.body].tolist()  # row-major body-to-world rotation
            a = self.ids.root_qvel
            vx, vy, vz = d.qvel[a : a + 3].tolist()
            speed = _rotor_speed_sum(thrust, p)
            k0, k1, k2 = (-c * speed for c in self._drag)
            b0 = k0 * (m[0] * vx + m[3] * vy + m[6] * vz)  # -drag * speed * (R^T v), body frame
            b1 = k1 * (m[1] * vx + m[4] * vy + m[7] * vz)
            b2 = k2 * (m[2] * vx + m[5] * vy + m[8] * vz)
            d.xfrc_applied[self.ids.body, :3] = (
                m[0] * b0 + m[1] * b1 + m[2] * b2,
                m[3] * b0 + m[4] * b1 + m[5] * b2,
                m[6] * b0 + m[7] * b1 + m[8] * b2,
            )
        return vbat, total

    def _substep(self):
        d, v, buf = self.data, self.ids.root_qvel, self._buf
        self._apply_pending()
        vbat, thrust_sum = self._actuate(1)
        i = buf.n
        x = buf.x[i]
        x[0:3] = d.qvel[v + 3 : v + 6]  # body rates before the step
        mujoco.mj_step(self.model, d)
        # after mj_step, xmat and qacc still describe the pre-step state (forward, then integrate)
        x[3:12] = d.xmat[self.ids.body]
        x[12:15] = d.qacc[v : v + 3]
        x[15] = thrust_sum
        buf.vbat.append(vbat)
        buf.n = i + 1
        self._step_i += 1

    def _advance_physics_only(self, n: int):
        while n > 0:
            self._apply_pending()
            nxt = self._pending[0][0] - self._step_i if self._pending else n
            seg = max(1, min(n, nxt))
            self._actuate(seg)
            mujoco.mj_step(self.model, self.data, seg)
            self._step_i += seg
            n -= seg

    # -------------------------------------------------------------------------------- sensors
    def _flush(self):
        buf = self._buf
        n = buf.n
        if n == 0:
            return
        i0 = self._step_i - n
        a = self.ids.root_qpos
        scalars = np.empty(11, np.float32)
        scalars[0] = i0 * self._h
        scalars[1:8] = self.data.qpos[a : a + 7]
        scalars[8], scalars[9], scalars[10] = float(self._airborne), self.time, self._t_liftoff
        # one packed input and output: each argument and result costs a dispatch or a transfer
        size = next(c for c in CHUNK_SIZES if c >= n)
        self._sens, self._noise_key, out = self._process(
            self._sens, self._noise_key, buf.x[:size], scalars, i0 % self._sensors.est_ratio, n
        )
        out = np.asarray(out)
        obs = out[: size * 9].reshape(size, 9)
        self._term_out = (bool(out[-4]), float(out[-3]), int(out[-2]))
        self._drop_u = float(out[-1])
        for j in range(n):
            self._hist.append((obs[j], buf.vbat[j]))
        self._buf = _Samples()

    def observe(self) -> tuple[np.ndarray, float]:
        """The log block now: ``(obs [9], vbat volts)``, ``obs_latency_s`` old, maybe a repeat."""
        if self.cfg.obs_drop_prob > 0 and self._drop_u < self.cfg.obs_drop_prob:
            self._drop_u = 1.0  # a drop hits the first observe() after an advance
            return self._last_obs
        obs, vbat = self._hist[0]
        self._last_obs = (np.asarray(obs, np.float32), _quantise_vbat(vbat))
        return self._last_obs

    @property
    def time(self) -> float:
        return self._step_i * self._h

    @property
    def airborne(self) -> bool:
        """The body has lifted off (:mod:`sim.episode`)."""
        return self._airborne

    @property
    def flight_time(self) -> float:
        """Airborne time (s): since liftoff, 0 before it."""
        return self.time - self._t_liftoff if self._airborne else 0.0

    def true_state(self) -> dict[str, np.ndarray]:
        """Ground truth: ``pos, quat, vel`` (world), ``omega`` (body), ``thrust`` [4], ``v_oc``."""
        a, v = self.ids.root_qpos, self.ids.root_qvel
        d = self.data
        return {
            "pos": d.qpos[a : a + 3].copy(),
            "quat": d.qpos[a + 3 : a + 7].copy(),
            "vel": d.qvel[v : v + 3].copy(),
            "omega": d.qvel[v + 3 : v + 6].copy(),
            "thrust": d.act.copy(),
            "v_oc": np.array(self._v_oc),
        }


_PROCESSORS: dict[str, Callable] = {}


def _chunk_processor(cfg: SimConfig) -> Callable:
    """The jitted sensor chunk of a config, shared by the instances of equal configs."""
    key_ = repr(cfg)
    if key_ in _PROCESSORS:
        return _PROCESSORS[key_]
    sm = SensorModel(cfg)
    h = 1.0 / cfg.physics_hz

    def process(sens, key, x, scalars, phase, n):
        """``x`` [L, 16]: rates, rotation, acceleration, thrust of each substep (the first ``n``
        valid); ``scalars`` [11]: t0, pos, quat, airborne, t_end, t_liftoff. Returns the filter
        state, the key and one packed ``[L·9 + 4]`` array (observations, airborne, t_liftoff,
        reason, a uniform for the drop). Compiled once per ``L`` in :data:`CHUNK_SIZES`."""
        size = x.shape[0]
        g = jnp.array([0.0, 0.0, -cfg.gravity])
        omega, rot, acc, thrust = x[:, 0:3], x[:, 3:12], x[:, 12:15], x[:, 15]
        t0, pos, quat, air = scalars[0], scalars[1:4], scalars[4:8], scalars[8] > 0
        t_end, t_lift = scalars[9], scalars[10]
        valid = jnp.arange(size) < n
        key, k = jax.random.split(key)
        noise = jax.random.normal(k, (size, 6))

        def body(s, xs):
            om, r, a, th, j, nz, ok = xs
            specific = r.reshape(3, 3).T @ (a - g)
            t = t0 + (j + 1) * h
            do_est = (phase + j) % sm.est_ratio == sm.est_ratio - 1
            s2 = sm.imu_step(s, om, specific, th, t, nz, do_est)
            s2 = jax.tree.map(lambda x, y: jnp.where(ok, x, y), s2, s)
            return s2, sm.quantise_obs(sm.read_obs(s2))

        xs = (omega, rot, acc, thrust, jnp.arange(size), noise, valid)
        sens, obs = jax.lax.scan(body, sens, xs)
        air, t_lift, reason = check_termination(pos, quat, air, t_lift, t_end, cfg)
        key, k_drop = jax.random.split(key)
        tail = jnp.stack([air.astype(jnp.float32), t_lift, reason.astype(jnp.float32),
                          jax.random.uniform(k_drop)])  # fmt: skip
        return sens, key, jnp.concatenate([obs.reshape(-1), tail])

    _PROCESSORS[key_] = fn = jax.jit(process)
    return fn


def _rotor_speed_sum(thrust, p: dyn.Params) -> float:
    """Sum over rotors of :func:`sim.dynamics.rotor_speed`, in Python floats (``thrust`` [4])."""
    c2, c1, c0 = p.thrust_poly
    a, b = p.rpm_poly
    total = 0.0
    for f in thrust:
        if f > c0:
            u = (-c1 + math.sqrt(max(c1 * c1 + 4 * c2 * (f - c0), 0.0))) / (2 * c2)
            total += a * u + b
        else:
            total += b * math.sqrt(max(f, 0.0) / c0)
    return total


def _quantise_vbat(vbat: float) -> float:
    """:func:`sim.sensors.quantise_vbat` in float32, without a JAX dispatch per observation."""
    return float(np.round(np.float32(vbat) * np.float32(1000.0)) / np.float32(1000.0))


class _Samples:
    """Per-substep IMU inputs of the current chunk, padded to ``CHUNK`` rows.

    ``x`` [CHUNK, 16]: body rates (3), body-to-world rotation (9, row-major), linear
    acceleration (3), total thrust (1) of each substep; ``vbat`` the loaded battery volts."""

    def __init__(self):
        self.x = np.zeros((CHUNK, 16), np.float32)
        self.vbat: list[float] = []
        self.n = 0

    def __len__(self):
        return self.n
