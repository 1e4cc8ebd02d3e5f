"""The fused Pallas rollout (interpret mode on CPU) against the XLA scan rollout."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbrl_jax.planning.base import batch_planner
from mbrl_jax.planning.config import CostConfig, RandomShooterConfig
from mbrl_jax.planning.costs import make_cost
from mbrl_jax.planning.fused import Tile, cuda_target, make_fused_score, supports
from mbrl_jax.planning.registry import make_model_planner, make_planner
from mbrl_jax.planning.rollout import ModelProblem, make_rollout

from .conftest import build, history

T = 3


def _assert_matches_scan(model, params, norm, cost, t, score, shapes):
    """``score``'s costs are the XLA scan's (rtol 1e-5) for candidates of each of ``shapes``."""
    ref = jax.jit(make_rollout(model, cost, t, backend="xla").score)
    got = jax.jit(score)
    problem = ModelProblem(params, norm, *history(model.spec))
    for shape in shapes:
        acts = 36000.0 + 3000.0 * jax.random.normal(jax.random.key(1), shape)
        want = ref(problem, acts, jax.random.key(0))
        np.testing.assert_allclose(got(problem, acts, jax.random.key(0)), want, rtol=1e-5)


def test_fused_score_matches_scan():
    """The library's loop (feature blocks, the in-kernel loop past the H-1 warm-up steps) gives
    the scan's fp32 costs: constant candidates with a carried extra channel, time-varying ones
    on a model with a predicted height (S = 10) and a carried battery voltage (S' = 11); a cost
    with a transition term is not the kernel's."""
    t, tile = 6, Tile(block_rows=16)
    cost = make_cost(CostConfig(action_weight=0.1, terminal_weight=2.0))
    model, params, norm = build(extra_channels=("vbat",))  # extra channel: carried constant
    score = make_fused_score(model.spec, cost, t, "float32", tile, interpret=True)
    _assert_matches_scan(model, params, norm, cost, t, score, [(24, 1, 4)])
    model, params, norm = build(
        extra_channels=("zrange", "vbat"), state_dim=10, delta_dims=(3, 4, 5, 9)
    )
    cost = make_cost(CostConfig(terminal_weight=1.0), model.spec)
    score = make_fused_score(model.spec, cost, t, "float32", tile, interpret=True)
    _assert_matches_scan(model, params, norm, cost, t, score, [(24, t, 4)])
    height = make_cost(CostConfig(name="hover_height"), model.spec)  # not the kernel's cost
    assert not supports(model.spec, height, "mean")
    with pytest.raises(ValueError, match="quadratic state cost"):
        make_rollout(model, height, t, backend="pallas")


@pytest.mark.parametrize("act,rtol", [("tanh2", 2e-2), ("exp", 1e-5)])
def test_fused_swish_forms(act, rtol):
    """The other forms of swish (``tanh2`` rounds the tanh argument to bf16 first, ``exp`` is
    ``x / (1 + exp(-x))``) give the scan's costs; the default ``tanh`` is every other test's."""
    model, params, norm = build()
    assert model.spec.activation == "swish"
    cost = make_cost(CostConfig())
    ref = jax.jit(make_rollout(model, cost, 5, backend="xla").score)
    tile = Tile(block_rows=16, act=act)
    score = make_fused_score(model.spec, cost, 5, "float32", tile, interpret=True)
    problem = ModelProblem(params, norm, *history(model.spec))
    acts = 36000.0 + 3000.0 * jax.random.normal(jax.random.key(2), (16, 1, 4))
    want = np.asarray(ref(problem, acts, jax.random.key(0)))
    got = np.asarray(jax.jit(score)(problem, acts, jax.random.key(0)))
    np.testing.assert_allclose(got, want, rtol=rtol)
    if act == "tanh2":  # the bf16 rounding is visible: not the exact function
        assert np.max(np.abs(got - want) / np.abs(want)) > 1e-6


def test_bad_tiles_are_refused():
    model, _, _ = build()
    cost = make_cost(CostConfig())
    with pytest.raises(ValueError, match="unknown act"):
        make_fused_score(model.spec, cost, 5, tile=Tile(act="erf"))
    with pytest.raises(ValueError, match="power of two"):
        make_fused_score(model.spec, cost, 5, tile=Tile(split=3))
    with pytest.raises(ValueError, match="unknown precision"):
        make_fused_score(model.spec, cost, 5, "float16")


@pytest.mark.parametrize(
    "shape,t_dim",
    [("16x4x1x1xunroll", 1), ("16x4x1x1xfori", 5), ("16x4x1x2xstream", 1),
     ("16x4x1x2xnloop", 5), ("16x4x1x2xcat", 5)],
)  # fmt: skip
def test_benchmark_loop_variants_match_scan(shape, t_dim):
    """The benchmark-only loops (``benchmarks/fused_variants.py``), one compile each: constant
    or time-varying candidates (``t_dim``) past the warm-up steps give the scan's costs (``cat``
    with constant candidates: :func:`test_use_tile_switches_every_rollout_to_a_variant`)."""
    from benchmarks.fused_variants import make_variant_score

    model, params, norm = build(extra_channels=("vbat",))
    cost = make_cost(CostConfig(action_weight=0.1, terminal_weight=2.0))
    score = make_variant_score(model.spec, cost, 5, "float32", shape, interpret=True)
    _assert_matches_scan(model, params, norm, cost, 5, score, [(24, t_dim, 4)])


def test_fused_planner_batched_and_bf16():
    model, params, norm = build()
    cfg = RandomShooterConfig(num_samples=32, horizon=T, backend="pallas")
    planner, _ = make_model_planner(model, cfg)
    ref_planner, ref_roll = make_model_planner(model, dataclasses.replace(cfg, backend="xla"))
    hs = [history(model.spec, seed=s) for s in (3, 4)]
    problem = ModelProblem(
        params, norm, jnp.stack([h[0] for h in hs]), jnp.stack([h[1] for h in hs])
    )
    keys = jax.random.split(jax.random.key(0), 2)
    bp, bref = batch_planner(planner), batch_planner(ref_planner)
    _, res = jax.jit(bp.plan)(bp.init(2), problem, keys)
    _, want = jax.jit(bref.plan)(bref.init(2), problem, keys)
    np.testing.assert_array_equal(res.action, want.action)
    # bf16 matmuls: the chosen candidate's fp32 cost is within 1e-3 of the fp32 optimum
    bf = dataclasses.replace(cfg, precision="bfloat16")
    planner_bf, _ = make_model_planner(model, bf)
    one = ModelProblem(params, norm, *hs[0])
    _, res_bf = jax.jit(planner_bf.plan)(planner_bf.init(), one, keys[0])
    _, res_32 = jax.jit(ref_planner.plan)(ref_planner.init(), one, keys[0])
    c_bf = ref_roll.score(one, res_bf.action[None, None], keys[0])[0]
    assert abs(float(c_bf) - float(res_32.cost)) <= 1e-3 * abs(float(res_32.cost))


def test_supports():
    model, _, _ = build()
    cost = make_cost(CostConfig())
    assert supports(model.spec, cost, "mean") and not supports(model.spec, cost, "ts1")
    with pytest.raises(ValueError, match="pallas"):
        make_rollout(model, cost, T, propagation="ts1", backend="pallas")


def test_kernel_lowers_to_triton():
    """Cross-lowering for CUDA on the CPU runs Pallas' Triton lowering: catches unsupported ops."""
    model, params, norm = build()
    cost = make_cost(CostConfig())
    problem = ModelProblem(params, norm, *history(model.spec))
    for prec in ("bfloat16", "tf32"):
        score = make_fused_score(model.spec, cost, T, prec)
        for shape in [(100, 1, 4), (100, T, 4)]:
            args = (problem, jnp.full(shape, 36000.0), jax.random.key(0))  # eager: outside
            try:
                with cuda_target():
                    lowered = jax.jit(score).trace(*args).lower(lowering_platforms=("cuda",))
            except RuntimeError as err:  # a jaxlib without CUDA lowering support
                pytest.skip(f"no CUDA cross-lowering here: {err}")
            assert "fused_rollout" in lowered.as_text()


@pytest.mark.parametrize("backend", ["xla", "pallas"])
def test_prepared_model_scores_like_raw_params(backend):
    """A problem carrying ``rollout.prepare(params, norm)`` scores exactly like raw params, for
    constant and time-varying candidates and the trajectories, and its plans choose the same."""
    model, params, norm = build()
    ro = make_rollout(model, make_cost(CostConfig()), T, backend=backend)
    raw = ModelProblem(params, norm, *history(model.spec))
    prep = raw._replace(params=jax.jit(ro.prepare)(params, norm))
    assert (prep.params.kernel is not None) == (backend == "pallas")
    for shape in [(24, 1, 4), (24, T, 4)]:
        acts = 36000.0 + 3000.0 * jax.random.normal(jax.random.key(1), shape)
        want = jax.jit(ro.score)(raw, acts, jax.random.key(0))
        np.testing.assert_allclose(
            jax.jit(ro.score)(prep, acts, jax.random.key(0)), want, rtol=1e-6
        )
    acts = jnp.full((5, T, 4), 36000.0)
    np.testing.assert_allclose(
        ro.trajectories(prep, acts, jax.random.key(0)),
        ro.trajectories(raw, acts, jax.random.key(0)),
        rtol=1e-6,
    )
    xla_prep = make_rollout(model, make_cost(CostConfig()), T, backend="xla").prepare(params, norm)
    if backend == "pallas":  # another rollout's operands are refused, not misread
        with pytest.raises(ValueError, match="no kernel operands"):
            ro.score(raw._replace(params=xla_prep), acts[:, :1], jax.random.key(0))


@pytest.mark.parametrize("b", [1, 10, 64])
def test_batched_plan_is_one_kernel_launch(b):
    """The batched flights' plan (``batch_planner``: vmap over B states, shared model) lowers to
    one fused-kernel launch for the whole batch at B = 1, 10, 64 (CUDA cross-lowering)."""
    model, params, norm = build()
    cfg = RandomShooterConfig(num_samples=128, horizon=T, backend="pallas", precision="bfloat16")
    score = make_fused_score(model.spec, make_cost(CostConfig()), T, "bfloat16")  # not interpret
    bp = batch_planner(make_planner(cfg, score))
    states, past = history(model.spec)
    problem = ModelProblem(
        params,
        norm,
        jnp.broadcast_to(states, (b, *states.shape)),
        jnp.broadcast_to(past, (b, 3, 4)),
    )
    args = (bp.init(b), problem, jax.random.split(jax.random.key(0), b))  # eager: outside
    try:
        with cuda_target():
            lowered = jax.jit(bp.plan).trace(*args).lower(lowering_platforms=("cuda",))
    except RuntimeError as err:  # a jaxlib without CUDA lowering support
        pytest.skip(f"no CUDA cross-lowering here: {err}")
    assert lowered.as_text().count("__gpu$xla.gpu.triton") == 1


def test_use_tile_switches_every_rollout_to_a_variant():
    """``benchmarks.fused_variants.use_tile`` (``--tile`` of the benchmarks) makes the rollouts
    built afterwards use its loop: ``cat``'s operands (joined lags: 4-d state weights) and the
    scan's costs; the library itself has no launch-shape state."""
    from benchmarks.fused_variants import use_tile
    from mbrl_jax.planning import fused

    model, params, norm = build()
    cost = make_cost(CostConfig())
    library = fused.make_fused_score
    try:
        assert str(use_tile("16x4x1x2xcatxtanh")) == "16x4x1x2xcatxtanh"
        ro = make_rollout(model, cost, 5, backend="pallas")
    finally:
        fused.make_fused_score = library
    assert ro.prepare(params, norm).kernel.ws.ndim == 4  # the library's is [E, HP, split, SP, c]
    _assert_matches_scan(model, params, norm, cost, 5, ro.score, [(24, 1, 4)])
