"""Policy network throughput: one minibatch gradient step and one forward pass of the APEX
actor-critic (`agent.policy`) per encoder architecture, on random observations.

    python -m benchmarks.policy_bench                       # CPU-sized batch (256)
    python -m benchmarks.policy_bench --batch 4096          # the PPO minibatch on a GPU
    python -m benchmarks.policy_bench --architectures "default, im2col"   # some rows only

A gradient step is `jax.grad` of sum(logits^2) + sum(value^2) followed by an SGD update, eight
of them in one `lax.scan` (so nothing is hoisted out of the loop); the forward pass is the
jitted `apply_policy`. Median of --repeats calls after a compiling one, the gradient steps fed
the parameters of the previous call. Writes
runs/benchmarks/policy-grad-<device>.json (or --out) after every row and prints a table last.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp

from apex_jax.agent.policy import PolicyConfig, apply_policy, init_policy
from apex_jax.core.config import doc_summary
from apex_jax.experiments.benchmarking import provenance, result_path, time_steps

ARCHITECTURES = {
    "strides (2,2,1) [default]": PolicyConfig(),
    "strides (1,2,2)": PolicyConfig(map_strides=(1, 2, 2)),
    "strides (2,1,2)": PolicyConfig(map_strides=(2, 1, 2)),
    "channels (16,32,64), strides (1,2,2)": PolicyConfig(
        map_channels=(16, 32, 64), map_strides=(1, 2, 2)
    ),
    "2 convs (32,64), strides (2,2)": PolicyConfig(map_channels=(32, 64), map_strides=(2, 2)),
    "default, bf16": PolicyConfig(compute_dtype="bfloat16"),
    "default, fused map encoders": PolicyConfig(fuse_maps=True),
    "default, bf16, fused map encoders": PolicyConfig(compute_dtype="bfloat16", fuse_maps=True),
    "default, im2col": PolicyConfig(conv_impl="im2col"),
    "default, xla conv": PolicyConfig(conv_impl="xla"),
    "default, bf16, im2col": PolicyConfig(compute_dtype="bfloat16", conv_impl="im2col"),
}
SCAN_STEPS = 8


def bench(name: str, config: PolicyConfig, batch: int, repeats: int) -> dict:
    """One row: gradient-step and forward-pass times of architecture `config` at `batch`."""
    key_params, key_obs = jax.random.split(jax.random.PRNGKey(0))
    params = init_policy(key_params, config)
    shapes = {
        "attr": config.attr_shape,
        "expl": config.expl_shape,
        "obst": config.obst_shape,
        "state": (config.state_size,),
    }
    keys = dict(zip(shapes, jax.random.split(key_obs, len(shapes)), strict=True))
    obs = {k: jax.random.normal(keys[k], (SCAN_STEPS, batch, *s)) for k, s in shapes.items()}

    def loss(p, o):
        logits, value = apply_policy(p, o, config)
        return jnp.sum(logits**2) + jnp.sum(value**2)

    def sgd_step(p, o):
        grads = jax.grad(loss)(p, o)
        return jax.tree.map(lambda a, g: a - 1e-4 * g, p, grads), None

    grad_steps = jax.jit(lambda p, o: jax.lax.scan(sgd_step, p, o)[0])
    forward = jax.jit(lambda p, o: apply_policy(p, o, config))
    grad, _ = time_steps(lambda p: grad_steps(p, obs), params, repeats)
    first = jax.tree.map(lambda x: x[0], obs)
    fwd, _ = time_steps(lambda _: forward(params, first), None, repeats)
    flops = forward.lower(params, first).compile().cost_analysis()
    flops = (flops[0] if isinstance(flops, list) else flops or {}).get("flops")
    return {
        "architecture": name,
        "map_channels": list(config.map_channels),
        "map_strides": list(config.map_strides),
        "batch": batch,
        "grad_step_ms": grad.median_s * 1e3 / SCAN_STEPS,
        "forward_ms": fwd.median_s * 1e3,
        "grad_compile_s": grad.compile_s,
        "forward_compile_s": fwd.compile_s,
        "forward_mflop_per_sample": flops / batch / 1e6 if flops else None,
        "repeats": repeats,
    }


def main() -> None:
    on_cpu = jax.devices()[0].platform == "cpu"
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument("--batch", type=int, default=256 if on_cpu else 4096)
    parser.add_argument("--repeats", type=int, default=3 if on_cpu else 8)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument(
        "--architectures",
        nargs="+",
        choices=list(ARCHITECTURES),
        default=list(ARCHITECTURES),
        metavar="NAME",
        help="rows to time, by name (default: all)",
    )
    args = parser.parse_args()
    out = args.out or result_path("policy-grad")
    out.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.architectures:
        rows.append(bench(name, ARCHITECTURES[name], args.batch, args.repeats))
        print(json.dumps(rows[-1]), flush=True)
        # Rewritten after every row: a run cut off by a lost machine keeps the rows it timed.
        result = provenance(ARCHITECTURES, rows=rows)
        out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\n{result['device']}  jax {result['jax_version']}  batch {args.batch}  -> {out}")
    print(f"{'architecture':40} {'grad step ms':>12} {'forward ms':>10} {'MFLOP/sample':>12}")
    for r in rows:
        mflop = r["forward_mflop_per_sample"]
        print(
            f"{r['architecture']:40} {r['grad_step_ms']:12.3f} {r['forward_ms']:10.3f} "
            f"{mflop if mflop is None else round(mflop, 2):>12}"
        )


if __name__ == "__main__":
    main()
