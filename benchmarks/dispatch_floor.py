"""The host's floor under one control step: what a dispatch and the action's copy back cost
with (almost) no GPU work, in JAX and in PyTorch, same process, same device.

A plan of W on the GPU is ~0.27 ms of kernels inside ~1-1.8 ms of wall time (``plan_profile.py
--mode step``), so the question issue 16's 0.30 ms target turns on is the host's share. Each case
below is one call from Python that ends with 4 floats on the host (as ``MPCController.act``
returns them), timed like ``mpc_throughput.py`` (p50 / p99 of the call, the action on the host):

* ``jax_op``: one jitted elementwise op on a ``[4]`` array (one kernel), ``np.asarray`` of it;
* ``jax_op_nocopy``: the same call, synchronised without the copy (dispatch + sync only);
  ``jax_op_pinned_out``: the output written straight into pinned host memory
  (``out_shardings`` with ``memory_kind="pinned_host"``);
* ``jax_K``: a chain of ``K`` tiny dependent matmuls ``x = tanh(x @ w_i)`` (``[8, 8]``: about K
  kernels, each ~2 us of GPU work), so the slope over K is the host's cost per kernel launch;
* ``jax_K_donated``: the same with a donated ``[8, 8]`` state carried between calls (as ``act``
  donates its state);
* ``torch_op``, ``torch_K`` (eager, one launch per op, ``.cpu()`` at the end),
  ``torch_graph_K`` (the K-op chain captured in one ``torch.cuda.CUDAGraph``, replayed, copied).

Run the process twice to see XLA's command buffers (CUDA graphs of the XLA ops):
``XLA_FLAGS=--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL python -m
benchmarks.dispatch_floor``. Prints JSON lines and a table; CPU runs work too (no graph rows).
"""

from __future__ import annotations

import argparse
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import timeit


def _stats(name: str, ms: np.ndarray, device: str, **extra) -> dict:
    line = {"case": name, "device": device, "p50_ms": round(float(np.median(ms)), 4)}
    line["p99_ms"] = round(float(np.percentile(ms, 99)), 4)
    line["min_ms"] = round(float(ms.min()), 4)
    line.update(extra, xla_flags=os.environ.get("XLA_FLAGS", ""))
    print(json.dumps(line), flush=True)
    return line


def jax_cases(ks, reps: int, device: str) -> list[dict]:
    """JAX rows: one op, and K-op chains with and without a donated carried state."""
    out = []
    x4 = jnp.ones((4,), jnp.float32)
    one = jax.jit(lambda x: x * 1.5 + 1.0)
    out.append(_stats("jax_op", timeit(lambda: np.asarray(one(x4)), reps), device, k=0))
    ms = timeit(lambda: one(x4).block_until_ready(), reps)  # dispatch + sync, no copy
    out.append(_stats("jax_op_nocopy", ms, device, k=0))
    try:  # the output written straight into pinned host memory (JAX's memories API)
        dev = jax.devices()[0]
        pinned = jax.sharding.SingleDeviceSharding(dev, memory_kind="pinned_host")
        one_h = jax.jit(lambda x: x * 1.5 + 1.0, out_shardings=pinned)
        ms = timeit(lambda: np.asarray(one_h(x4)), reps)
        out.append(_stats("jax_op_pinned_out", ms, device, k=0))
    except Exception as e:  # noqa: BLE001 - a backend without host memory kinds: say so
        print(json.dumps({"case": "jax_op_pinned_out", "error": f"{type(e).__name__}: {e}"}))
    for k in ks:
        ws = jnp.stack([jnp.eye(8) * 0.9 + 0.01 * i for i in range(k)])

        def chain(x, ws=ws):
            for i in range(ws.shape[0]):  # unrolled: k dependent ops, not a loop kernel
                x = jnp.tanh(x @ ws[i])
            return x, x[0, :4]

        f = jax.jit(chain)
        x = jnp.ones((8, 8), jnp.float32)
        ms = timeit(lambda f=f, x=x: np.asarray(f(x)[1]), reps)
        out.append(_stats(f"jax_{k}", ms, device, k=k))
        g = jax.jit(chain, donate_argnums=(0,))
        box = {"x": jnp.ones((8, 8), jnp.float32)}

        def call(g=g, box=box):
            box["x"], a = g(box["x"])
            return np.asarray(a)

        out.append(_stats(f"jax_{k}_donated", timeit(call, reps), device, k=k))
    return out


def torch_cases(ks, reps: int) -> list[dict]:
    """PyTorch rows on the same device kind (CUDA if present, else CPU)."""
    try:
        import torch
    except ImportError:
        return []
    dev = "cuda" if torch.cuda.is_available() else "cpu"
    name = torch.cuda.get_device_name() if dev == "cuda" else "cpu"
    out = []
    x4 = torch.ones(4, device=dev)
    ms = timeit(lambda: (x4 * 1.5 + 1.0).cpu().numpy(), reps)
    out.append(_stats("torch_op", ms, name, k=0))
    for k in ks:
        ws = torch.stack([torch.eye(8, device=dev) * 0.9 + 0.01 * i for i in range(k)])

        def chain(x, ws=ws):
            for i in range(ws.shape[0]):
                x = torch.tanh(x @ ws[i])
            return x[0, :4]

        x = torch.ones(8, 8, device=dev)
        ms = timeit(lambda x=x, chain=chain: chain(x).cpu().numpy(), reps)
        out.append(_stats(f"torch_{k}", ms, name, k=k))
        if dev == "cuda":
            static_x = x.clone()
            stream = torch.cuda.Stream()
            stream.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(stream):  # warm up off the default stream, as the docs ask
                for _ in range(3):
                    chain(static_x)
            torch.cuda.current_stream().wait_stream(stream)
            graph = torch.cuda.CUDAGraph()
            with torch.cuda.graph(graph):
                static_out = chain(static_x)
            host = torch.empty(4, pin_memory=True)

            def replay(graph=graph, static_out=static_out, host=host):
                graph.replay()
                host.copy_(static_out)  # synchronous copy: the action on the host
                return host.numpy()

            out.append(_stats(f"torch_graph_{k}", timeit(replay, reps), name, k=k))
    return out


def print_table(lines: list[dict]) -> None:
    print(f"\n{'case':<20} {'p50 ms':>9} {'p99 ms':>9} {'min ms':>9}  device")
    for ln in lines:
        print(
            f"{ln['case']:<20} {ln['p50_ms']:>9.4f} {ln['p99_ms']:>9.4f} {ln['min_ms']:>9.4f}"
            f"  {ln['device']}"
        )
    per = {}
    for prefix in ("jax", "torch", "torch_graph"):
        rows = {ln["k"]: ln["p50_ms"] for ln in lines if ln["case"] == f"{prefix}_{ln['k']}"}
        if len(rows) >= 2:
            k0, k1 = min(rows), max(rows)
            per[prefix] = round((rows[k1] - rows[k0]) / (k1 - k0) * 1e3, 2)
    if per:
        print("host cost per added kernel (us, p50 slope):", json.dumps(per))
        print(json.dumps({"per_kernel_us": per}))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--ks", type=int, nargs="+", default=[1, 8, 27])
    p.add_argument("--reps", type=int, default=500)
    args = p.parse_args(argv)
    if min(args.ks) < 1 or args.reps < 3:
        p.error("--ks must be >= 1 and --reps >= 3")
    dev = jax.devices()[0]
    device = f"{dev.platform}: {getattr(dev, 'device_kind', dev.platform)}"
    print(json.dumps({"device": device, "jax": jax.__version__}), flush=True)
    lines = jax_cases(args.ks, args.reps, device) + torch_cases(args.ks, args.reps)
    print_table(lines)


if __name__ == "__main__":
    main()
