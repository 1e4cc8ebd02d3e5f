"""One set of defaults on robots unlike the nominal one: takeoff, and (``--learn``) learning.

    python -m benchmarks.robustness                 # takeoff of every variant, 256 flights each
    python -m benchmarks.robustness --quick         # 32 flights each (CI smoke)
    python -m benchmarks.robustness --learn --variants nominal,heavy15   # + the main job each
    python -m benchmarks.robustness --takeoff-pd 300,20   # the takeoff with attitude feedback

Each variant is a set of :class:`sim.config.SimConfig` overrides (body, motors, battery, sensors,
radio timing). The takeoff part flies the takeoff of the ``--experiment`` config (a
:class:`sim.episode.TakeoffProfile`: ``learn_hover``'s open-loop ramp by default,
``hover_drift``'s with attitude feedback) of the *nominal* equilibrium PWM (what a user would
configure, not the variant's true hover), the same takeoff ``--learn`` learns with, and reports
at the hand-over: the share of flights >= ``liftoff_height`` above rest, the true height and
vertical speed (p5 / p50 / p95), and flights already ended (tipped over). ``--learn`` runs the
learning experiment (``experiment`` config, default the CPU default) on each variant with the
same defaults and reports its last rollout's table row.

``--takeoff-pd KP,KD`` sets that takeoff's attitude feedback (the profile's ``kp``, ``kd``,
and ``kd_yaw`` / ``torque_limit`` of :class:`~mbrl_jax.hardware.pd.AttitudePD`'s defaults):
each takeoff step commands the ramp's PWMs plus the attitude PD's torques on the step's
observation (:func:`mbrl_jax.hardware.pd.takeoff_command`, the rule of the simulated flights
and the hardware loop). The hand-over tilt and body rate show what it buys; with ``--learn``
the experiment flies the same takeoff (``takeoff.kp=KP takeoff.kd=KD takeoff.kd_yaw=...``).

Prints one JSON line per variant and a closing table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.hardware.pd import AttitudePD, takeoff_command
from sim import dynamics as dyn
from sim.config import SimConfig
from sim.episode import TakeoffProfile, rest_height, takeoff_gains, takeoff_schedule
from sim.fast_env import make_env

NOMINAL_P_EQ = 36344.1  # planner.p_eq of conf/planner/*.yaml: the nominal robot's hover PWM

VARIANTS: dict[str, dict] = {
    "nominal": {},
    "heavy15": dict(mass=0.027 * 1.15),
    "light10": dict(mass=0.027 * 0.9),
    "battery_3.70V": dict(battery_v0_range=[3.70, 3.70]),
    "battery_4.20V": dict(battery_v0_range=[4.20, 4.20]),
    "weak_m2": dict(thrust_scale=[1.0, 0.9, 1.0, 1.0]),
    "slow_motors": dict(motor_tau=0.06),
    "noisy_imu": dict(gyro_vibration_dps=3.0, accel_vibration=1.5),
    "laggy_radio": dict(obs_latency_s=0.02, cmd_delay_s=0.012, obs_drop_prob=0.08),
}


def _handover_fn(cfg: SimConfig, hz: float, flights: int, gains=None):
    env = make_env(cfg, hz)

    def command(s, u):  # the env quantises and bounds the PWMs as the firmware does
        return takeoff_command(u, s.obs, gains, xp=jnp)

    @jax.jit
    def run(schedule, key):
        s = jax.vmap(env.reset)(jax.random.split(key, flights))

        def body(s, u):
            return jax.vmap(env.step)(s, command(s, u)), None

        s, _ = jax.lax.scan(body, s, schedule)
        rpy = jax.vmap(dyn.euler_from_quat)(s.quat)
        tilt = jnp.degrees(jnp.max(jnp.abs(rpy[:, :2]), axis=1))
        rate = jnp.degrees(jnp.linalg.norm(s.omega[:, :2], axis=1))
        return s.pos[:, 2] - rest_height(cfg), s.vel[:, 2], s.done, tilt, rate

    return run


def experiment_takeoff(experiment: str) -> TakeoffProfile:
    """The takeoff profile of an experiment config (``conf/experiment/<name>.yaml``)."""
    from mbrl_jax.config import compose, freeze

    return freeze(compose([f"experiment={experiment}"])).takeoff


def pd_profile(kp: float, kd: float, base: TakeoffProfile | None = None) -> TakeoffProfile:
    """``base`` (default :class:`TakeoffProfile`'s) with attitude feedback ``kp``, ``kd`` (and
    the attitude PD's yaw-rate gain and torque limit)."""
    pd = AttitudePD(np.zeros(4))
    return dataclasses.replace(
        base or TakeoffProfile(), kp=kp, kd=kd, kd_yaw=pd.kd_yaw, torque_limit=pd.limit
    )


def takeoff_stats(cfg: SimConfig, profile: TakeoffProfile, hz: float, flights: int, seed: int):
    """Hand-over statistics of ``flights`` takeoffs of ``profile`` (with its feedback, if any)."""
    sched = jnp.asarray(takeoff_schedule(profile, NOMINAL_P_EQ, hz))
    run = _handover_fn(cfg, hz, flights, takeoff_gains(profile))
    h, vz, done, tilt, rate = (np.asarray(x) for x in run(sched, jax.random.key(seed)))
    pct = lambda x: [float(np.percentile(x, q)) for q in (5, 50, 95)]  # noqa: E731
    return {
        "airborne_at_handover": float(np.mean(h >= cfg.liftoff_height)),
        "height_m_p5_p50_p95": pct(h),
        "vz_mps_p5_p50_p95": pct(vz),
        "tilt_deg_p50_p95": pct(tilt)[1:],
        "roll_pitch_rate_dps_p50_p95": pct(rate)[1:],
        "ended_during_takeoff": float(np.mean(done)),
    }


def learn_stats(overrides: dict, experiment: str, seed: int, profile: TakeoffProfile | None = None):
    """Runs ``scripts/learn.py``'s experiment on a variant; its last table row. ``profile``:
    the takeoff's attitude feedback (its gains; default the experiment's takeoff)."""
    from mbrl_jax.config import compose, freeze, to_yaml
    from mbrl_jax.experiment.learn_hover import Experiment

    ov = [f"experiment={experiment}", f"seed={seed}", "progress=false", "experiment.plots=false"]
    ov += [f"sim.{k}={json.dumps(v)}" for k, v in overrides.items()]
    if profile is not None:
        ov += [f"takeoff.{k}={getattr(profile, k)}" for k in ("kp", "kd", "kd_yaw", "torque_limit")]
    dcfg = compose(ov)
    cfg = freeze(dcfg)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        rows = Experiment(cfg, d, config_text=to_yaml(dcfg)).run(progress=False)
    last = rows[-1]
    return {**dataclasses.asdict(last), "learn_wall_s": time.perf_counter() - t0}


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated names")
    ap.add_argument("--flights", type=int, default=None, help="takeoff flights per variant")
    ap.add_argument("--hz", type=float, default=50.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="32 flights per variant")
    ap.add_argument("--learn", action="store_true", help="also run the learning experiment")
    ap.add_argument("--experiment", default="learn_hover", help="experiment config for --learn")
    ap.add_argument(
        "--takeoff-pd", default=None, metavar="KP,KD", help="takeoff with attitude feedback"
    )
    args = ap.parse_args(argv)
    pd_gains = None
    if args.takeoff_pd is not None:
        try:
            pd_gains = tuple(float(x) for x in args.takeoff_pd.split(","))
        except ValueError:
            pd_gains = ()
        if len(pd_gains) != 2 or not all(g >= 0 for g in pd_gains):
            ap.error(f"--takeoff-pd {args.takeoff_pd!r}: expected KP,KD, two numbers >= 0")
    profile = experiment_takeoff(args.experiment)
    if pd_gains is not None:
        profile = pd_profile(*pd_gains, profile)
    gains = takeoff_gains(profile)
    flights = args.flights or (32 if args.quick else 256)
    names = [v for v in args.variants.split(",") if v]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        ap.error(f"unknown variant(s) {unknown}; known: {list(VARIANTS)}")
    out = []
    for name in names:
        ov = VARIANTS[name]
        cfg = SimConfig(**ov)
        stats = takeoff_stats(cfg, profile, args.hz, flights, args.seed)
        rec = {"bench": "robustness", "variant": name, "overrides": ov, "flights": flights,
               "hz": args.hz, "device": jax.devices()[0].device_kind, "takeoff_pd": pd_gains,
               "experiment": args.experiment, "takeoff_gains": gains,
               **stats}  # fmt: skip
        if args.learn:
            rec["learn"] = learn_stats(
                ov, args.experiment, args.seed, None if pd_gains is None else profile
            )
        print(json.dumps(rec), flush=True)
        out.append(rec)
    print(f"\nexperiment={args.experiment}; takeoff feedback (kp, kd, kd_yaw, limit): {gains}")
    head = f"{'variant':<14} {'airborne':>8} {'h p5/p50/p95 (cm)':>20} {'vz p50 (m/s)':>12}"
    head += f" {'tilt p50/p95':>12} {'rate p50/p95':>12} {'tipped':>6}" + (
        "  last rollout: lifted, at cap, mean time" if args.learn else ""
    )
    print(head)
    for r in out:
        h = "/".join(f"{100 * x:.1f}" for x in r["height_m_p5_p50_p95"])
        line = f"{r['variant']:<14} {r['airborne_at_handover']:>8.0%} {h:>20} "
        tilt = "/".join(f"{x:.1f}" for x in r["tilt_deg_p50_p95"])
        rate = "/".join(f"{x:.0f}" for x in r["roll_pitch_rate_dps_p50_p95"])
        line += f"{r['vz_mps_p5_p50_p95'][1]:>12.2f} {tilt:>12} {rate:>12}"
        line += f" {r['ended_during_takeoff']:>6.0%}"
        if "learn" in r:
            lr = r["learn"]
            line += (
                f"  {lr['frac_liftoff']:.0%}, {lr['frac_at_cap']:.0%}, {lr['mean_time_ms']:.0f} ms"
            )
        print(line)
    return out


if __name__ == "__main__":
    main()
