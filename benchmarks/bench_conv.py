"""The MinAtar Q network's conv, two ways, side by side: ``lax.conv`` (``conv_impl=xla``) against
the patches-times-kernel matmul (``conv_impl=matmul``), for one gradient step of a squared TD loss
(forward of online and target nets, backward, Adam) on ``rows`` parameter sets vmapped (seeds x
variants, as the MinAtar comparison batches them), ``--inner`` steps inside one ``lax.scan`` so
dispatch does not count.  Rounds alternate the two implementations.

    python benchmarks/bench_conv.py --rows 1,24 --out DIR     # GPU or CPU
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from anstep_jax.networks import QNetworkMinAtar  # noqa: E402


def make_steps(impl: str, rows: int, batch: int, channels: int, actions: int, inner: int):
    net = QNetworkMinAtar(num_actions=actions, conv_impl=impl)
    tx = optax.adam(2.5e-4)
    obs0 = jnp.zeros((1, 10, 10, channels))

    def init(key):
        p = net.init(key, obs0)
        return p, p, tx.init(p)

    def step(carry, key):
        params, target, opt = carry
        k1, k2, k3 = jax.random.split(key, 3)
        obs = jax.random.bernoulli(k1, 0.2, (batch, 10, 10, channels)).astype(jnp.float32)
        nxt = jax.random.bernoulli(k2, 0.2, (batch, 10, 10, channels)).astype(jnp.float32)
        act = jax.random.randint(k3, (batch,), 0, actions)
        y = 0.99 * net.apply(target, nxt).max(-1)

        def loss(p):
            q = jnp.take_along_axis(net.apply(p, obs), act[:, None], 1)[:, 0]
            return jnp.mean((q - y) ** 2)

        g = jax.grad(loss)(params)
        upd, opt = tx.update(g, opt, params)
        return (optax.apply_updates(params, upd), target, opt), None

    def run(carry, key):
        keys = jax.random.split(key, inner)
        carry, _ = jax.lax.scan(jax.vmap(step), carry, jax.vmap(lambda k: jax.random.split(k, rows))(keys))
        return carry

    carry = jax.jit(jax.vmap(init))(jax.random.split(jax.random.PRNGKey(0), rows))
    return jax.jit(run, donate_argnums=0), carry


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", default="1,24")
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--channels", type=int, default=4, help="MinAtar planes (Breakout 4, Seaquest 10)")
    ap.add_argument("--inner", type=int, default=50)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", default="")
    a = ap.parse_args(argv)
    results = []
    for rows in [int(r) for r in a.rows.split(",")]:
        fns = {impl: make_steps(impl, rows, a.batch, a.channels, 6, a.inner) for impl in ("xla", "matmul")}
        times = {impl: [] for impl in fns}
        compile_s = {}
        for impl, (fn, carry) in fns.items():
            t = time.perf_counter()
            carry = jax.block_until_ready(fn(carry, jax.random.PRNGKey(1)))
            compile_s[impl] = time.perf_counter() - t
            fns[impl] = (fn, carry)
        for r in range(a.rounds):
            for impl, (fn, carry) in fns.items():
                t = time.perf_counter()
                carry = jax.block_until_ready(fn(carry, jax.random.PRNGKey(2 + r)))
                times[impl].append((time.perf_counter() - t) / a.inner * 1e6)
                fns[impl] = (fn, carry)
        row = dict(rows=rows, batch=a.batch, channels=a.channels,
                   **{f"{k}_us_per_step": float(np.median(v)) for k, v in times.items()},
                   **{f"{k}_first_call_s": round(v, 2) for k, v in compile_s.items()})
        row["matmul_speedup"] = row["xla_us_per_step"] / row["matmul_us_per_step"]
        results.append(row)
        print(json.dumps(row), flush=True)
    dev = jax.devices()[0]
    print(f"\n{dev.platform}:{dev.device_kind}, jax {jax.__version__}, {time.strftime('%Y-%m-%d')}, "
          f"`bench_conv.py {' '.join(argv if argv is not None else sys.argv[1:])}`\n")
    print("| rows | xla conv us/step | matmul conv us/step | matmul speed-up |")
    print("|---|---|---|---|")
    for r in results:
        print(f"| {r['rows']} | {r['xla_us_per_step']:.1f} | {r['matmul_us_per_step']:.1f} | {r['matmul_speedup']:.2f}x |")
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "bench_conv.json").write_text(json.dumps(dict(device=str(dev), rows=results), indent=1))


if __name__ == "__main__":
    main()
