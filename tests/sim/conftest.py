"""Shared helpers for the sim tests: noise-free configs and in-air starting states."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import pytest

from sim.config import SimConfig


def clean_cfg(**overrides) -> SimConfig:
    """Deterministic physics: no noise, delays, drops, quantisation, asymmetry, sag or drag."""
    base = dict(
        gyro_noise_density_dps=0.0,
        accel_noise_density_g=0.0,
        gyro_vibration_dps=0.0,
        accel_vibration=0.0,
        obs_latency_s=0.0,
        cmd_delay_s=0.0,
        obs_drop_prob=0.0,
        quantisation="none",
        thrust_scale_std=0.0,
        battery_enabled=False,
        battery_v0_range=[3.85, 3.85],
        rotor_drag=False,
        pwm_bits=16,
        init_attitude_deg=0.0,
    )
    base.update(overrides)
    return SimConfig(**base)


def in_air(state, z=1.5, thrust=None, vel=(0.0, 0.0, 0.0)):
    """A reset state moved to height ``z`` (airborne), rotors at ``thrust`` N each."""
    th = (
        state.thrust if thrust is None else jnp.broadcast_to(jnp.asarray(thrust, jnp.float32), (4,))
    )
    return state.replace(
        pos=state.pos.at[2].set(z), thrust=th, vel=jnp.asarray(vel, jnp.float32), airborne=True
    )


def rollout(env, state, pwm_seq):
    """Runs ``pwm_seq [T, 4]`` from ``state``; returns the stacked states ``[T, ...]``."""

    def body(s, a):
        s = env.step(s, a)
        return s, s

    return jax.lax.scan(body, state, pwm_seq)[1]


@pytest.fixture(scope="session")
def clean():
    return clean_cfg()


def replace(cfg: SimConfig, **kw) -> SimConfig:
    return dataclasses.replace(cfg, **kw)
