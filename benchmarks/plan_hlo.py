"""The optimized HLO of the W plan, to tell whether two checkouts compile the same work.

W: the random shooter, N=5000 constant candidates, T=12, E=5 members of 2x250, hover cost. For
each precision it writes ``<prefix>_<precision>.hlo`` (XLA's compiled module with source
locations and numbered names stripped) and prints a hash and its line count. Run it against
two checkouts with the same script and ``diff`` the files::

    PYTHONPATH=/path/to/old python benchmarks/plan_hlo.py /tmp/old
    PYTHONPATH=$PWD python benchmarks/plan_hlo.py /tmp/new
    diff /tmp/old_float32.hlo /tmp/new_float32.hlo

It only uses APIs that exist since the planners' registry (``make_model_planner``), so older
checkouts run it too (benchmarks/RESULTS.md, issue 19 item 5).
"""

from __future__ import annotations

import argparse
import hashlib
import re

import jax
import jax.numpy as jnp

from mbrl_jax.models.dynamics import DynamicsSpec, Normalizer, make_dynamics
from mbrl_jax.planning.config import RandomShooterConfig
from mbrl_jax.planning.registry import make_model_planner
from mbrl_jax.planning.rollout import ModelProblem


def plan_hlo(precision: str) -> str:
    """The W plan's compiled HLO text at ``precision``, locations and name suffixes removed."""
    spec = DynamicsSpec()
    model = make_dynamics(spec)
    params = model.init(jax.random.key(0))
    s, a = spec.in_state_dim, spec.action_dim
    norm = Normalizer(jnp.zeros(s), jnp.ones(s), jnp.zeros(a), jnp.full(a, 65535.0),
                      jnp.zeros(spec.state_dim), jnp.ones(spec.state_dim))  # fmt: skip
    problem = ModelProblem(
        params, norm, jnp.zeros((spec.history, s)), jnp.full((spec.history - 1, a), 36000.0)
    )
    planner, _ = make_model_planner(model, RandomShooterConfig(precision=precision))
    lowered = jax.jit(planner.plan).lower(planner.init(), problem, jax.random.key(1))
    text = lowered.compile().as_text()
    text = text[text.index("HloModule") :]
    lines = [ln for ln in text.splitlines() if not re.match(r"^\d+ [\"{]", ln)]  # location tables
    text = "\n".join(lines)
    text = re.sub(r", metadata=\{[^}]*\}", "", text)
    text = re.sub(r",? ?stack_frame_id=\d+", "", text)
    return re.sub(r"\.\d+", "", text)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("prefix", help="write <prefix>_<precision>.hlo")
    ap.add_argument("--precisions", default="float32,bfloat16")
    args = ap.parse_args(argv)
    for precision in args.precisions.split(","):
        text = plan_hlo(precision)
        with open(f"{args.prefix}_{precision}.hlo", "w") as f:
            f.write(text)
        digest = hashlib.sha256(text.encode()).hexdigest()[:16]
        print(f"{precision}: sha256 {digest}, {text.count(chr(10)) + 1} lines")


if __name__ == "__main__":
    main()
