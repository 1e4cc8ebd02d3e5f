"""Training throughput: the JAX trainer against a PyTorch implementation of the same training.

Workload (the paper's retraining at its final data size, Lambert et al. 2019 sec. IV):
E=5 members of 52 -> 250 -> 250 -> 2x9 swish MLPs, 10,000 stacked transitions, 60 epochs of
minibatch 32 per member (313 Adam steps per epoch), Gaussian NLL with the PETS log-variance
bounds and their 0.01 penalty, Adam lr 5e-4, each member its own bootstrap resample, reshuffled
every epoch. Both implementations get the same normalised inputs, targets, bootstrap indices and
initial weights; neither validates (the evaluation is a small fraction of an epoch).

* ``jax``: :func:`mbrl_jax.training.make_trainer`'s jitted epoch (one ``lax.scan`` over the
  minibatches, all members through the vmapped parameter axis), called once per epoch;
* ``torch``: plain PyTorch, batched ``bmm`` over the member axis, ``torch.optim.Adam``, one Python
  step per minibatch (what one writes without trying hard); ``--compile`` adds ``torch_compile``
  (the step wrapped in ``torch.compile``).

Prints one JSON line per implementation (``impl, device, E, rows, epochs, batch, seconds,
epochs_per_s, steps_per_s, ms_per_step, warmup_s, wall_s, epoch_s_min_max, final_loss,
loadavg_1m``) and a table.
``seconds`` is the median epoch after the first one, times ``epochs``, so a burst of
load from other processes does not decide it; ``wall_s`` is the real total including the first
epoch, ``epoch_s_min_max`` the spread, ``warmup_s`` what the first epoch took beyond the median
(compilation for JAX and ``torch.compile``). ``final_loss`` (training loss of the last epoch) checks
that both did the same training. ``loadavg_1m`` is the host's load when the line was written:
PyTorch's OpenMP threads slow down by an order of magnitude while other processes share the
cores (``--torch-threads 1`` avoids that), so compare lines taken on a quiet machine.

Usage::

    python -m benchmarks.train_throughput            # full: 60 epochs (a few minutes on 2 cores)
    python -m benchmarks.train_throughput --quick    # 4 epochs, under a minute on 2 cores
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import cpu_name
from mbrl_jax.data.history import Stacked
from mbrl_jax.models.dynamics import DynamicsSpec, fit_normalizer, make_dynamics
from mbrl_jax.models.ensemble import member_weights
from mbrl_jax.training import TrainConfig, make_trainer
from mbrl_jax.training.trainer import bucket_size, pad_rows


def device_name() -> str:
    d = jax.devices()[0]
    return f"cpu: {cpu_name()}" if d.platform == "cpu" else f"{d.platform}: {d.device_kind}"


def make_data(spec: DynamicsSpec, rows: int, seed: int = 0) -> Stacked:
    """Stacked rows of a stable random linear system driven by PWMs (content is irrelevant)."""
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(rows, spec.history, spec.state_dim)).astype(np.float32)
    a = 256.0 * rng.integers(120, 170, size=(rows, spec.history, spec.action_dim))
    feats = np.concatenate([s.reshape(rows, -1), ((a - 36000.0) / 3000.0).reshape(rows, -1)], 1)
    mix = rng.normal(scale=0.3 / np.sqrt(feats.shape[1]), size=(feats.shape[1], spec.state_dim))
    ns = np.tanh(feats @ mix) + 0.05 * rng.normal(size=(rows, spec.state_dim))
    return Stacked(s, a.astype(np.float32), ns.astype(np.float32), np.arange(rows))


def bench_jax(spec, data, cfg, epochs, key):
    model = make_dynamics(spec)
    trainer = make_trainer(model, cfg)
    n = len(data.rows)
    norm = fit_normalizer(spec, data)
    padded = pad_rows(
        (data.states, data.actions, data.next_states), bucket_size(n, cfg.bucket_rows)
    )
    x, y = trainer.encode(norm, *padded)
    tdata = trainer.make_train_data(x, y, jnp.asarray(n, jnp.int32), jax.random.key(1))
    params = model.init(key)
    state = trainer.init(params)
    times = []
    for _ in range(epochs):
        t0 = time.perf_counter()
        state, m = trainer.epoch(state, tdata, jax.random.key(2))
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t0)
    shared = {
        "x": np.asarray(x)[:n],
        "y": np.asarray(y)[:n],
        "boot": np.asarray(tdata.boot)[:, :n],
        "layers": [(np.asarray(w), np.asarray(b)) for w, b in member_weights(params)],
        "max_logvar": np.asarray(params["max_logvar"]),
        "min_logvar": np.asarray(params["min_logvar"]),
    }
    return times, float(m["loss"]), shared


def bench_torch(shared, cfg, epochs, device, compile_step=False):
    import torch
    import torch.nn.functional as F

    dev = torch.device(device)
    t = lambda a: torch.as_tensor(np.array(a, np.float32), device=dev)  # a writable copy
    x, y = t(shared["x"]), t(shared["y"])
    boot = torch.as_tensor(np.array(shared["boot"]), dtype=torch.long, device=dev)
    e, n = boot.shape
    s_dim = y.shape[1]
    ws = [t(w).requires_grad_() for w, _ in shared["layers"]]
    bs = [t(b)[:, None, :].requires_grad_() for _, b in shared["layers"]]
    max_lv = t(shared["max_logvar"]).requires_grad_()
    min_lv = t(shared["min_logvar"]).requires_grad_()
    params = [*ws, *bs, max_lv, min_lv]
    opt = torch.optim.Adam(params, lr=cfg.lr)
    bsz = cfg.batch_size

    def loss_fn(xb, yb):
        h = xb
        for w, b in zip(ws[:-1], bs[:-1], strict=True):
            h = F.silu(torch.baddbmm(b, h, w))
        out = torch.baddbmm(bs[-1], h, ws[-1])
        mean, raw = out[..., :s_dim], out[..., s_dim:]
        lv = max_lv - F.softplus(max_lv - raw)
        lv = min_lv + F.softplus(lv - min_lv)
        nll = 0.5 * ((mean - yb) ** 2 * torch.exp(-lv) + lv)
        return nll.sum(-1).mean() + cfg.bound_penalty * (max_lv.sum() - min_lv.sum())

    def step(xb, yb):
        opt.zero_grad(set_to_none=True)
        loss = loss_fn(xb, yb)
        loss.backward()
        opt.step()
        return loss.detach()

    run = torch.compile(step) if compile_step else step
    gen = torch.Generator(device="cpu").manual_seed(0)

    def epoch():
        perm = torch.argsort(torch.rand(e, n, generator=gen), dim=1).to(dev)
        rows = torch.gather(boot, 1, perm)
        total, count = torch.zeros((), device=dev), 0
        for i in range(0, n, bsz):
            r = rows[:, i : i + bsz]
            loss = run(x[r], y[r])
            total += loss * r.shape[1]
            count += r.shape[1]
        return total / count

    sync = (lambda: torch.cuda.synchronize()) if dev.type == "cuda" else (lambda: None)
    times = []
    for _ in range(epochs):
        t0 = time.perf_counter()
        loss = epoch()
        sync()
        times.append(time.perf_counter() - t0)
    return times, float(loss)


def record(impl, device, args, times, loss, steps_per_epoch):
    """One JSON line; ``times`` are the wall seconds of each epoch, the first one compiling."""
    times = np.asarray(times)
    rest = times[1:] if times.size > 1 else times
    per_epoch = float(np.median(rest))
    line = {
        "impl": impl,
        "device": device,
        "E": args.members,
        "rows": args.rows,
        "epochs": args.epochs,
        "batch": args.batch,
        "seconds": round(per_epoch * args.epochs, 3),
        "epochs_per_s": round(1.0 / per_epoch, 3),
        "steps_per_s": round(steps_per_epoch / per_epoch, 1),
        "ms_per_step": round(1e3 * per_epoch / steps_per_epoch, 4),
        "warmup_s": round(max(float(times[0]) - per_epoch, 0.0), 2),
        "wall_s": round(float(times.sum()), 2),
        "epoch_s_min_max": [round(float(rest.min()), 3), round(float(rest.max()), 3)],
        "final_loss": round(loss, 4),
        "loadavg_1m": round(os.getloadavg()[0], 2),
    }
    print(json.dumps(line), flush=True)
    return line


def print_table(lines):
    print(
        f"\n{lines[0]['device']}: E={lines[0]['E']}, {lines[0]['rows']} rows, batch "
        f"{lines[0]['batch']}, {lines[0]['epochs']} epochs"
    )
    head = f"{'impl':<14}{'seconds':>10}{'epochs/s':>10}{'ms/step':>10}{'warmup s':>11}{'loss':>9}"
    print(head)
    print("-" * len(head))
    base = next((ln for ln in lines if ln["impl"] == "torch"), None)
    for ln in lines:
        speed = f"  x{base['seconds'] / ln['seconds']:.2f} vs torch" if base else ""
        print(
            f"{ln['impl']:<14}{ln['seconds']:>10.2f}{ln['epochs_per_s']:>10.2f}"
            f"{ln['ms_per_step']:>10.3f}{ln['warmup_s']:>11.2f}{ln['final_loss']:>9.3f}{speed}"
        )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="4 epochs (under a minute on 2 cores)")
    p.add_argument("--epochs", type=int, help="default 60, 4 with --quick")
    p.add_argument("--rows", type=int, default=10_000)
    p.add_argument("--members", type=int, default=5)
    p.add_argument("--hidden", type=int, nargs="+", default=[250, 250])
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--no-torch", action="store_true", help="skip the PyTorch baseline")
    p.add_argument("--compile", action="store_true", help="also time torch.compile of the step")
    p.add_argument(
        "--torch-threads",
        type=int,
        default=None,
        help="torch.set_num_threads (default: torch's own, one per core)",
    )
    args = p.parse_args(argv)
    if args.epochs is None:
        args.epochs = 4 if args.quick else 60
    spec = DynamicsSpec(num_members=args.members, hidden=tuple(args.hidden), history=4)
    cfg = TrainConfig(
        batch_size=args.batch, bucket_rows=1024, progress=False, val_fraction=0.0, weight_decay=0.0
    )
    data = make_data(spec, args.rows)
    steps = -(-args.rows // args.batch)
    device = device_name()
    lines = []
    times, loss, shared = bench_jax(spec, data, cfg, args.epochs, jax.random.key(0))
    lines.append(record("jax", device, args, times, loss, steps))
    if not args.no_torch:
        try:
            import torch
        except ImportError:
            print(json.dumps({"impl": "torch", "skipped": "torch not installed"}))
        else:
            tdev = (
                "cuda"
                if jax.devices()[0].platform == "gpu" and torch.cuda.is_available()
                else "cpu"
            )
            tname = (
                f"gpu: {torch.cuda.get_device_name()}" if tdev == "cuda" else f"cpu: {cpu_name()}"
            )
            res = bench_torch(shared, cfg, args.epochs, tdev)
            lines.append(record("torch", tname, args, *res, steps))
            if args.compile:
                res = bench_torch(shared, cfg, args.epochs, tdev, compile_step=True)
                lines.append(record("torch_compile", tname, args, *res, steps))
    print_table(lines)
    return lines


if __name__ == "__main__":
    main()
