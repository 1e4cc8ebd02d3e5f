"""PyTorch baselines of planning workload W, for :mod:`benchmarks.mpc_throughput`.

The same plan as the project's random shooter with propagation ``mean``: sample N constant
candidates on the 256 grid, roll every candidate through every member for T steps from one
H-step history, score with the hover cost, return the argmin. One rollout, run four ways:

* ``eager``: batched ``baddbmm`` per layer over ``[E, N]`` rows, the history re-concatenated every
  step, one Python call per kernel (what one writes without trying hard);
* ``graph``: the whole plan (sampling, rollout, argmin) captured once in a
  ``torch.cuda.CUDAGraph`` and replayed, so a plan is one launch from the host (CUDA only);
* ``compile``: the whole plan through ``torch.compile(mode=...)`` (``max-autotune`` by default:
  Inductor's fused kernels, autotuned matmul templates and, on CUDA, its own CUDA graphs);
* :class:`MbrlLibPlanner`: mbrl-lib's ``GaussianMLP`` (``mbrl==0.2.0``, installed ``--no-deps``)
  called once per step in a Python horizon loop, as mbrl-lib's own planners do (eager, fp32).

Each at a precision of :data:`PRECISIONS`: ``float32`` (fp32 matmuls, TF32 off), ``tf32``
(fp32 tensors, TF32 tensor-core matmuls; CUDA), ``bfloat16`` (weights and the MLP's activations
in bf16, fp32 accumulation inside the matmuls; the state history and the cost stay fp32, as in
the project's bf16 planner; on a CPU with AMX oneDNN runs these matmuls on it).

All take the JAX model's weights and normaliser (numpy) so costs can be checked against the
project's on identical candidates (:meth:`TorchPlanner.score`). Nothing here imports JAX.
"""

from __future__ import annotations

import contextlib

import numpy as np
import torch
import torch.nn.functional as F

PRECISIONS = ("float32", "tf32", "bfloat16")
MODES = ("eager", "graph", "compile")


@contextlib.contextmanager
def matmul_precision(precision: str):
    """fp32 matmuls as ``precision`` asks (TF32 on only for ``tf32``) inside the block."""
    old = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision("high" if precision == "tf32" else "highest")
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(old)


class TorchPlanner:
    """PyTorch W planner.

    Args:
      layers: ``[(W [E, in, out], b [E, out]), ...]`` numpy, input to output (the JAX layout).
      norm: dict of numpy ``state_mean, state_std [S'], action_low, action_high [A],
        target_mean, target_std [S]``.
      delta: ``[S]`` bool, dims predicted as a change of state.
      cost_w: ``[S]`` hover-cost weights on squared raw states.
      history, num_samples, horizon: H, N, T.
      p_eq, sigma, grid_lo, grid_hi: candidate sampling (grid indices ``[grid_lo, grid_hi]``).
      device: torch device string.
      precision: one of :data:`PRECISIONS`.
      mode: one of :data:`MODES`; ``compile_mode`` is ``torch.compile``'s ``mode``.
    """

    def __init__(
        self,
        layers,
        norm,
        delta,
        cost_w,
        history,
        num_samples,
        horizon,
        p_eq,
        sigma,
        grid_lo,
        grid_hi,
        device="cpu",
        precision="float32",
        mode="eager",
        compile_mode="max-autotune",
    ):
        if precision not in PRECISIONS:
            raise ValueError(f"unknown precision '{precision}'; known: {list(PRECISIONS)}")
        if mode not in MODES:
            raise ValueError(f"unknown mode '{mode}'; known: {list(MODES)}")
        if mode == "graph" and not str(device).startswith("cuda"):
            raise ValueError("mode 'graph' (torch.cuda.CUDAGraph) needs a CUDA device")
        if precision == "tf32" and not str(device).startswith("cuda"):
            raise ValueError("precision 'tf32' needs a CUDA device")
        t = lambda a: torch.as_tensor(np.array(a, np.float32), device=device)
        self.dtype = torch.bfloat16 if precision == "bfloat16" else torch.float32
        self.w = [t(w).to(self.dtype) for w, _ in layers]
        self.b = [t(b)[:, None, :].to(self.dtype) for _, b in layers]
        self.norm = {k: t(v) for k, v in norm.items()}
        self.delta = torch.as_tensor(np.asarray(delta, bool), device=device)
        self.cost_w = t(cost_w)
        self.h, self.n, self.t_len = history, num_samples, horizon
        self.s = self.norm["target_mean"].shape[0]
        p_eq = np.asarray(p_eq, np.float64)
        self.k_lo = torch.as_tensor(np.ceil((p_eq - sigma) / 256), device=device).long()
        self.k_hi = torch.as_tensor(np.floor((p_eq + sigma) / 256), device=device).long()
        self.grid = (grid_lo, grid_hi)
        self.device, self.precision, self.mode = device, precision, mode
        self._compile_mode = compile_mode
        self._plan = self._plan_body
        self._graph = None
        if mode == "compile":
            with matmul_precision(precision):
                self._plan = torch.compile(self._plan_body, mode=compile_mode, fullgraph=True)

    def forward(self, x):
        """``[E, M, D]`` fp32 -> ``[E, M, S]`` fp32 member means (normalised targets)."""
        x = x.to(self.dtype)
        for w, b in zip(self.w[:-1], self.b[:-1], strict=True):
            x = F.silu(torch.baddbmm(b, x, w))
        return torch.baddbmm(self.b[-1], x, self.w[-1])[..., : self.s].float()

    def rollout(self, cand, states, past):
        """``cand [N, A]`` raw PWMs, ``states [H, S']``, ``past [H-1, A]`` raw -> ``[N]`` costs."""
        nm = self.norm
        e, n, h = self.w[0].shape[0], cand.shape[0], self.h
        s_hist = ((states - nm["state_mean"]) / nm["state_std"]).expand(e, n, *states.shape)
        scale = lambda a: 2.0 * (a - nm["action_low"]) / (nm["action_high"] - nm["action_low"]) - 1
        a_n = scale(cand)
        a_hist = torch.cat([a_n[:, None], scale(past).expand(n, h - 1, -1)], dim=1)
        cost = torch.zeros(e, n, device=cand.device)
        sx = states.shape[-1]
        for _ in range(self.t_len):
            a_flat = a_hist.reshape(1, n, -1).expand(e, -1, -1)
            x = torch.cat([s_hist.reshape(e, n, -1), a_flat], -1)
            y = self.forward(x) * nm["target_std"] + nm["target_mean"]
            cur = s_hist[:, :, 0, : self.s] * nm["state_std"][: self.s] + nm["state_mean"][: self.s]
            nxt = torch.where(self.delta, cur + y, y)
            cost = cost + (nxt**2 * self.cost_w).sum(-1)
            nxt_n = (nxt - nm["state_mean"][: self.s]) / nm["state_std"][: self.s]
            nxt_n = torch.cat([nxt_n, s_hist[:, :, 0, self.s : sx]], dim=-1)
            s_hist = torch.cat([nxt_n[:, :, None], s_hist[:, :, :-1]], dim=2)
            a_hist = torch.cat([a_n[:, None], a_hist[:, :-1]], dim=1)
        return cost.mean(0)

    def sample(self, gen=None):
        u = torch.rand(self.n, self.k_lo.shape[0], generator=gen, device=self.device)
        k = self.k_lo + (u * (self.k_hi - self.k_lo + 1)).long()
        return (k.clamp(*self.grid) * 256).float()

    def _plan_body(self, states, past, gen=None):
        cand = self.sample(gen)
        cost = self.rollout(cand, states, past)
        i = torch.argmin(cost).reshape(1)  # index_select: no host sync (capturable)
        return cand.index_select(0, i)[0], cost.index_select(0, i)[0]

    def _capture(self, states, past):
        """Records the whole plan in a CUDA graph over static input buffers (default generator:
        its Philox offset advances on every replay, so each replay draws new candidates)."""
        self._st, self._pa = states.clone(), past.clone()
        side = torch.cuda.Stream()
        side.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(side):
            for _ in range(3):  # warm-up on a side stream, as torch.cuda.graph requires
                self._plan_body(self._st, self._pa)
        torch.cuda.current_stream().wait_stream(side)
        self._graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(self._graph):
            self._out = self._plan_body(self._st, self._pa)

    @torch.no_grad()
    def plan(self, states, past, gen=None):
        """One plan: ``(action [A], cost [])`` tensors on the device (``gen``: eager only)."""
        with matmul_precision(self.precision):
            if self.mode == "graph":
                if self._graph is None:
                    self._capture(states, past)
                self._st.copy_(states)
                self._pa.copy_(past)
                self._graph.replay()
                return self._out
            if self.mode == "compile":
                return self._plan(states, past)
            return self._plan(states, past, gen)

    @torch.no_grad()
    def score(self, cand, states, past) -> np.ndarray:
        """``[N]`` costs of given candidates (numpy in and out) by this precision's rollout."""
        t = lambda a: torch.as_tensor(np.array(a, np.float32), device=self.device)
        with matmul_precision(self.precision):
            return self.rollout(t(cand), t(states), t(past)).cpu().numpy()


class MbrlLibPlanner(TorchPlanner):
    """The same plan with mbrl-lib's ``GaussianMLP`` as the model (one call per horizon step)."""

    def __init__(self, layers, *args, device="cpu", **kw):
        kw = {**kw, "precision": "float32", "mode": "eager"}
        super().__init__(layers, *args, device=device, **kw)
        from mbrl.models import GaussianMLP

        e, d, hid = layers[0][0].shape
        s = self.s
        self.model = GaussianMLP(
            in_size=d,
            out_size=s,
            device=device,
            num_layers=len(layers) - 1,
            ensemble_size=e,
            hid_size=hid,
            deterministic=False,
            activation_fn_cfg={"_target_": "torch.nn.SiLU"},
        )
        linears = [m for m in self.model.modules() if type(m).__name__ == "EnsembleLinearLayer"]
        with torch.no_grad():
            for lin, (w, b) in zip(linears, layers, strict=True):
                lin.weight.copy_(torch.as_tensor(np.asarray(w, np.float32)))
                lin.bias.copy_(torch.as_tensor(np.asarray(b, np.float32))[:, None, :])
        self.model.eval()

    def forward(self, x):
        mean, _ = self.model(x)
        return mean
