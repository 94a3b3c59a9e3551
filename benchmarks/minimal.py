"""The floor of XLA:CPU on the reference workload: a JAX kernel with only what the
straightforward peers compute (MAE, RMSE, max |e|, diverged), no assumption extremes, no
chattering or timing metrics, timed beside the hand-tuned Numba kernel in one process.

    python benchmarks/minimal.py                 # 32 768 rows, 500 steps, both dtypes
    python benchmarks/minimal.py --rows 100000 --steps 2000

It writes the same arithmetic as ``workload.run_numpy`` (RK4 stages as an inner scan,
polynomial sin/cos, ``lax.map`` over sub-chunks, sharded over the host devices) and checks
its four metrics against the Numba baseline before timing. Whatever the engine adds (every metric,
the flags) comes on top of this; if this kernel does not reach the tuned one, the engine
cannot either without another code generator.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import tuned as T  # first: it sets numba's target before numba loads
import workload as W


def kernel(P, n_steps: int):
    """Metrics of one sub-chunk; ``P``: the ``workload.PARAM_ORDER`` rows, each ``[n]``."""
    import jax
    import jax.numpy as jnp

    from boundjax.engine.fastmath import poly_sincos

    mc, m, l, a, alpha, beta, g_low, K, q = P[:9]  # noqa: E741  (the paper's symbols)
    xa, xw, xp, xo, da, dw, dp, do, th0, om0, Ts, x_max = P[9:]
    mt, h = mc + m, Ts

    def rhs(th, om, v):
        s, c = poly_sincos(th)
        den = l * (4.0 / 3.0 - m * (c * c) / mt)
        return om, (a * s - m * l * (om * om) * c * s / mt) / den + (c / mt) / den * v

    def sample(carry, k):
        th, om, n, s_abs, s_e2, e_max, div = carry
        t = k * Ts
        sz, cz = poly_sincos(xw * t + xp)
        e = th - (xo + xa * sz)
        sv = (om - xa * (cz * xw)) + beta * e
        u = -(alpha * jnp.abs(sv) + K) / g_low * jnp.tanh(q * sv)
        live = ~div
        n = n + live.astype(th.dtype)
        s_abs = s_abs + jnp.where(live, jnp.abs(e), 0.0)
        s_e2 = s_e2 + jnp.where(live, e * e, 0.0)
        e_max = jnp.where(live, jnp.maximum(e_max, jnp.abs(e)), e_max)

        def stage(c, ab):
            (ka, kb), (ia, ib) = c
            ah = ab[0] * h
            k_ = rhs(th + ah * ka, om + ah * kb, u + do + da * poly_sincos(dw * (t + ah) + dp)[0])
            return (k_, (ia + ab[1] * k_[0], ib + ab[1] * k_[1])), None

        z = jnp.zeros_like(th)
        ab = jnp.asarray([[0.0, 0.5, 0.5, 1.0], [1.0, 2.0, 2.0, 1.0]], th.dtype).T
        (_, (ia, ib)), _ = jax.lax.scan(stage, ((z, z), (z, z)), ab)
        th_n, om_n = th + h * (ia / 6), om + h * (ib / 6)
        ok = jnp.isfinite(th_n) & jnp.isfinite(om_n) & jnp.isfinite(u)
        div = div | ~(ok & (jnp.abs(th_n) <= x_max) & (jnp.abs(om_n) <= x_max))
        return (
            jnp.where(div, th, th_n),
            jnp.where(div, om, om_n),
            n,
            s_abs,
            s_e2,
            e_max,
            div,
        ), None

    z = jnp.zeros_like(th0)
    carry = (th0, om0, z, z, z, z, jnp.zeros(th0.shape, bool))
    ks = jnp.arange(n_steps, dtype=th0.dtype)
    (_, _, n, s_abs, s_e2, e_max, div), _ = jax.lax.scan(sample, carry, ks)
    n = jnp.maximum(n, 1.0)
    return s_abs / n, jnp.sqrt(s_e2 / n), e_max, div


def build(P: np.ndarray, n_steps: int, sub_rows: int, kernel=kernel):
    """``(compiled, placed)``: ``kernel`` sharded over the devices, ``lax.map`` inside."""
    import jax
    from jax.sharding import NamedSharding, PartitionSpec

    from boundjax.engine.batching import AXIS, compiler_options, mesh

    n_local = P.shape[1] // len(jax.devices())
    count = max(1, n_local // sub_rows)

    def local(P):
        parts = P.reshape(P.shape[0], count, n_local // count).transpose(1, 0, 2)
        out = jax.lax.map(lambda p: kernel(tuple(p), n_steps), parts)
        return jax.tree.map(lambda a: a.reshape(-1), out)

    spec = PartitionSpec(None, AXIS)
    body = jax.shard_map(
        local, mesh=mesh(), in_specs=spec, out_specs=PartitionSpec(AXIS), check_vma=False
    )
    placed = jax.device_put(P, NamedSharding(mesh(), spec))
    return jax.jit(body).lower(placed).compile(compiler_options=compiler_options()), placed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", type=int, default=32768)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--sub-rows", type=int, default=256)  # 1 KiB float32 arrays: hoisted
    ap.add_argument("--repeats", type=int, default=4)
    args = ap.parse_args()
    W.setup_jax(devices=2)
    import jax

    for dtype in ("float32", "float64"):
        _, _, scn = W.draw(args.rows, args.steps, dtype)
        p = T.params(scn, dtype)
        P = W.numba_pack(p)
        if P.shape[1] % (2 * args.sub_rows):
            raise SystemExit(f"--rows must be a multiple of 2 x --sub-rows = {2 * args.sub_rows}")
        compiled, placed = build(P, args.steps, args.sub_rows)
        packed = T.pack(p)
        T.run_tuned(packed, 2)  # compile the tuned kernel
        want = W.run_numba(P, args.steps)
        got = jax.device_get(compiled(placed))
        W.check_agreement(
            {"mae": got[0], "rmse": got[1], "max_abs_e": got[2], "diverged": got[3]},
            want,
            dtype,
            "minimal kernel",
        )
        best = {"minimal": np.inf, "tuned": np.inf}
        for _ in range(args.repeats):  # interleaved
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(placed))
            best["minimal"] = min(best["minimal"], time.perf_counter() - t0)
            t0 = time.perf_counter()
            T.run_tuned(packed, args.steps)
            best["tuned"] = min(best["tuned"], time.perf_counter() - t0)
        rate = {k: args.rows * args.steps / v for k, v in best.items()}
        print(
            f"{dtype}: minimal JAX kernel {rate['minimal']:.3g}, Numba tuned {rate['tuned']:.3g} "
            f"trajectory-steps/s; ratio {rate['minimal'] / rate['tuned']:.2f}"
        )


if __name__ == "__main__":
    main()
