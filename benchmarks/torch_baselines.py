"""PyTorch baselines of planning workload W, for :mod:`benchmarks.mpc_throughput`.

The same plan as the project's random shooter with propagation ``mean``: sample N constant
candidates on the 256 grid, roll every candidate through every member for T steps from one
H-step history, score with the hover cost, return the argmin. Two implementations:

* :class:`TorchPlanner`: plain PyTorch, batched ``baddbmm`` per layer over ``[E, N]`` rows, the
  history re-concatenated every step (what one writes without trying hard); ``compile=True`` wraps
  the rollout in ``torch.compile``;
* :class:`MbrlLibPlanner`: mbrl-lib's ``GaussianMLP`` (``mbrl==0.2.0``, installed ``--no-deps``)
  called once per step in a Python horizon loop, as mbrl-lib's own planners do.

Both take the JAX model's weights and normaliser (numpy) so costs can be checked across
implementations on identical candidates (:meth:`score`). Nothing here imports JAX.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


class TorchPlanner:
    """Plain-PyTorch W planner.

    Args:
      layers: ``[(W [E, in, out], b [E, out]), ...]`` numpy, input to output (the JAX layout).
      norm: dict of numpy ``state_mean, state_std [S'], action_low, action_high [A],
        target_mean, target_std [S]``.
      delta: ``[S]`` bool, dims predicted as a change of state.
      cost_w: ``[S]`` hover-cost weights on squared raw states.
      history, num_samples, horizon: H, N, T.
      p_eq, sigma, grid_lo, grid_hi: candidate sampling (grid indices ``[grid_lo, grid_hi]``).
      device: torch device string; compile: wrap the rollout in ``torch.compile``.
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
        compile=False,
    ):
        t = lambda a: torch.as_tensor(np.asarray(a, np.float32), device=device)
        self.w = [t(w) for w, _ in layers]
        self.b = [t(b)[:, None, :] for _, b in layers]
        self.norm = {k: t(v) for k, v in norm.items()}
        self.delta = torch.as_tensor(np.asarray(delta, bool), device=device)
        self.cost_w = t(cost_w)
        self.h, self.n, self.t_len = history, num_samples, horizon
        self.s = self.norm["target_mean"].shape[0]
        p_eq = np.asarray(p_eq, np.float64)
        self.k_lo = torch.as_tensor(np.ceil((p_eq - sigma) / 256), device=device).long()
        self.k_hi = torch.as_tensor(np.floor((p_eq + sigma) / 256), device=device).long()
        self.grid = (grid_lo, grid_hi)
        self.device = device
        self._rollout = torch.compile(self.rollout, fullgraph=True) if compile else self.rollout

    def forward(self, x):
        """``[E, M, D] -> [E, M, S]`` member means (normalised targets)."""
        for w, b in zip(self.w[:-1], self.b[:-1], strict=True):
            x = F.silu(torch.baddbmm(b, x, w))
        return torch.baddbmm(self.b[-1], x, self.w[-1])[..., : self.s]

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

    def sample(self, gen):
        u = torch.rand(self.n, self.k_lo.shape[0], generator=gen, device=self.device)
        k = self.k_lo + (u * (self.k_hi - self.k_lo + 1)).long()
        return (k.clamp(*self.grid) * 256).float()

    @torch.no_grad()
    def plan(self, states, past, gen):
        """One plan: ``(action [A], cost [])`` tensors on the device."""
        cand = self.sample(gen)
        cost = self._rollout(cand, states, past)
        i = torch.argmin(cost)
        return cand[i], cost[i]

    @torch.no_grad()
    def score(self, cand, states, past) -> np.ndarray:
        t = lambda a: torch.as_tensor(np.asarray(a, np.float32), device=self.device)
        return self._rollout(t(cand), t(states), t(past)).cpu().numpy()


class MbrlLibPlanner(TorchPlanner):
    """The same plan with mbrl-lib's ``GaussianMLP`` as the model (one call per horizon step)."""

    def __init__(self, layers, *args, device="cpu", **kw):
        super().__init__(layers, *args, device=device, compile=False, **kw)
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
