"""``benchmarks/sim_vs_real.py``: closed-loop sim flights, the rows it leaves out, its output."""

from __future__ import annotations

import jax
import numpy as np

from benchmarks import sim_vs_real as S
from mbrl_jax.data.dataset import make_dataset
from mbrl_jax.experiment.flights import collect_random, pd_random_flight_policy
from mbrl_jax.hardware.pd import AttitudePD
from sim.fast_env import make_env
from sim.pwm import hover_pwm


def test_pd_policy_without_perturbation_is_the_attitude_pd():
    p_eq = np.array([36000.0, 37000.0, 38000.0, 35000.0])
    obs = np.random.default_rng(0).normal(0.0, [80, 80, 30, 10, 10, 20, 1, 1, 9.8], (6, 9))
    obs[0, :5] = [400.0, -400.0, 900.0, 30.0, -30.0]  # every torque past the limit
    pol = pd_random_flight_policy(p_eq, 0.0, kp=50.0, kd=8.0, kd_yaw=10.0, limit=3000.0)
    _, got = jax.jit(pol.step)(None, obs.astype(np.float32), jax.random.key(0))
    ref = AttitudePD(p_eq, kp=50.0, kd=8.0, kd_yaw=10.0, limit=3000.0)
    np.testing.assert_allclose(np.asarray(got), [ref.act(o) for o in obs], rtol=0, atol=0.05)


def test_pd_policy_perturbs_on_the_grid_inside_the_box():
    p_eq = np.full(4, 36000.0)
    obs = np.zeros((64, 9), np.float32)
    obs[:, 3] = 10.0  # roll 10 deg: the PD asks for -500 PWM of roll torque
    _, pwm = pd_random_flight_policy(p_eq, 5000.0, kp=50.0)[0](None, obs, jax.random.key(1))
    pwm = np.asarray(pwm)
    centre = AttitudePD(p_eq, kp=50.0).act(obs[0])
    assert np.all(pwm % 256 == 0)
    assert np.all(np.abs(pwm - centre) <= 5000.0 + 256) and pwm.std(0).min() > 2000.0
    # the perturbations are centred on the PD's command, not on p_eq
    np.testing.assert_allclose(pwm.mean(0), centre, atol=1000.0)


def test_closed_loop_rows_leave_out_the_impacts():
    sim_cfg, _ = S.sim_config([])
    env = make_env(sim_cfg, S.HZ)
    p_eq = hover_pwm(sim_cfg)
    policy = pd_random_flight_policy(p_eq, 5000.0, *S.PD_GAINS)
    ds, trajs = collect_random(env, jax.random.key(1), 400, p_eq=p_eq, policy=policy)
    cut = S.collision_rows(ds, trajs, sim_cfg)
    acc = np.abs(ds.next_states[:, 6:]).max(1)
    assert 0 < cut.sum() < len(ds) // 4
    # each flight loses a tail, never a row in the middle
    for f in np.unique(ds.flight_ids):
        c = cut[ds.flight_ids == f]
        assert not np.any(c[:-1] & ~c[1:])
    # no kept row's next state is an impact; the real log's largest |acceleration| is 14 m/s^2
    assert acc[~cut].max() < 20.0


def test_unwrap_yaw_makes_a_turn_past_180_continuous():
    yaw = np.array([170.0, 178.0, -174.0, -166.0, 10.0, 12.0])
    states = np.zeros((6, 9), np.float32)
    states[:, 5] = yaw
    nxt = np.roll(states, -1, axis=0)
    nxt[[3, 5], 5] = [-158.0, 14.0]
    ds = make_dataset(states=states, actions=np.zeros((6, 4)), next_states=nxt,
                      flight_ids=np.array([0, 0, 0, 0, 1, 1]))  # fmt: skip
    out = S.unwrap_yaw(ds)
    np.testing.assert_allclose(out.states[:, 5], [170, 178, 186, 194, 10, 12])
    np.testing.assert_allclose(out.next_states[:, 5], [178, 186, 194, 202, 12, 14])


def test_calibrated_sim_is_the_defaults_with_the_fitted_noise():
    cal, _ = S.sim_config([], "calibrated")
    nominal, _ = S.sim_config(["gyro_vibration_dps=12.0", "accel_vibration=2.8"])
    assert cal == nominal and cal != S.sim_config([])[0]


def test_closed_loop_run_reports_every_dim(capsys):
    (line,) = S.main(["--points", "300", "--seed", "3", "--controller", "pd",
                      "--sim-set", "accel_vibration=2.0"])  # fmt: skip
    assert line["controller"] == "pd" and line["pd_gains"] == list(S.PD_GAINS)
    assert line["seed"] == 3 and line["sim_set"] == ["accel_vibration=2.0"]
    assert line["sim_file"] == "crazyflie"
    for src in ("real", "sim"):
        assert set(line[src]["ridge_rmse"]) == set(line["ratio"])
    assert line["real"]["flights"] == 128 and line["sim"]["rows"] > 100
    assert all(np.isfinite(v) and v > 0 for v in line["ratio"].values())
    printed = capsys.readouterr().out
    assert "sim (pd)" in printed and "ratio" in printed
