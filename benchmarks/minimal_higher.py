"""The floor of XLA:CPU on the order-3 motor and the two-link arm: JAX kernels with only
what the straightforward peers compute, timed beside the engine and the Numba peer.

    python benchmarks/minimal_higher.py                     # both plants, 40 960 rows x 1000 steps
    python benchmarks/minimal_higher.py --plants arm --rows 100000 --steps 2000

Each kernel writes ``peers_higher``'s Numba arithmetic in ``jax.numpy`` (polynomial
sin/cos, RK4 unrolled, d carried from t + h to the next sample, ``minimal.build``'s
sub-chunks over the host devices) and computes the peers' metrics only (MAE, RMSE,
max |e|, peak |u| in the norms, diverged). They are checked against the Numba peer before
timing. The engine (``higher.engine``, as ``sweep`` runs it) computes the same columns
(``Sim.columns``) and ``engine_all`` every column and flag: ``engine / minimal`` is what
the engine's generality costs, ``engine_all / engine`` what the other columns cost, and
``minimal / numba`` the most an engine on XLA:CPU could reach against the peer without
another code generator.
"""

from __future__ import annotations

import argparse
import functools
import os

import higher as H
import numpy as np
import peers_higher as P
import workload as W


def _metrics(stats):
    """(mae, rmse, max_abs_e, peak_u, diverged) from the scan's accumulators."""
    import jax.numpy as jnp

    n, s_abs, s_e2, e_max, u_max, div = stats
    n = jnp.maximum(n, 1.0)
    return s_abs / n, jnp.sqrt(s_e2 / n), e_max, u_max, div


def _count(stats, e_norm, u_norm):
    """The accumulators with a sample's ||e|| and ||u|| (none after divergence)."""
    import jax.numpy as jnp

    n, s_abs, s_e2, e_max, u_max, div = stats
    live = ~div
    add = lambda a, v: a + jnp.where(live, v, 0.0)  # noqa: E731
    top = lambda a, v: jnp.where(live, jnp.maximum(a, v), a)  # noqa: E731
    return (n + live.astype(n.dtype), add(s_abs, e_norm), add(s_e2, e_norm * e_norm),
            top(e_max, e_norm), top(u_max, u_norm), div)  # fmt: skip


def _rk4(rate, ys, h, v_now, v_half, v_end):
    """One RK4 step of ``rate(ys, v)`` with v held per stage time (t, t + h/2, t + h)."""
    k1 = rate(ys, v_now)
    k2 = rate([y + 0.5 * h * k for y, k in zip(ys, k1, strict=True)], v_half)
    k3 = rate([y + 0.5 * h * k for y, k in zip(ys, k2, strict=True)], v_half)
    k4 = rate([y + h * k for y, k in zip(ys, k3, strict=True)], v_end)
    ks = zip(ys, k1, k2, k3, k4, strict=True)
    return [y + h * ((a + 2 * b + 2 * c + d) / 6) for y, a, b, c, d in ks]


def _frozen(ys, new, u_values, x_max, div):
    """The next state and the divergence flag: a non-finite or out-of-bound row keeps ys."""
    import jax.numpy as jnp

    ok = np.bool_(True)
    for v in (*new, *u_values):
        ok = ok & jnp.isfinite(v)
    for v in new:
        ok = ok & (jnp.abs(v) <= x_max)
    div = div | ~ok
    return [jnp.where(div, o, n) for o, n in zip(ys, new, strict=True)], div


def motor_kernel(p, n_steps: int):
    """``peers_higher._motor_kernel``'s loop on ``MOTOR_PARAMS`` rows, each ``[n]``."""
    import jax
    import jax.numpy as jnp

    from boundjax.engine.fastmath import poly_sincos

    J, b, Km, R, L, alpha, beta, g_low, K, q, xa, xw, xp, xo, da, dw, dp, do = p[:18]
    x0, x1, x2, h, x_max = p[18:]
    f1, f2, g = -(Km * Km + R * b) / (J * L), -(R / L + b / J), Km / (J * L)

    def dist(t):
        return do + da * poly_sincos(dw * t + dp)[0]

    def rate(ys, v):
        return ys[1], ys[2], f1 * ys[1] + f2 * ys[2] + g * v

    def sample(carry, k):
        ys, stats, d_now = carry
        t = k * h
        sz, cz = poly_sincos(xw * t + xp)
        e = ys[0] - (xo + xa * sz)
        s = beta * beta * e + 2 * beta * (ys[1] - xa * xw * cz) + (ys[2] + xa * xw * xw * sz)
        u = -(alpha * jnp.abs(s) + K) / g_low * jnp.tanh(q * s)
        stats = _count(stats, jnp.abs(e), jnp.abs(u))
        d_half, d_end = dist(t + 0.5 * h), dist(t + h)
        new = _rk4(rate, ys, h, u + d_now, u + d_half, u + d_end)
        ys, div = _frozen(ys, new, (u,), x_max, stats[-1])
        return (ys, (*stats[:-1], div), d_end), None

    z = jnp.zeros_like(x0)
    stats = (z, z, z, z, z, jnp.zeros(x0.shape, bool))
    carry = ([x0, x1, x2], stats, dist(z))
    (_, stats, _), _ = jax.lax.scan(sample, carry, jnp.arange(n_steps, dtype=x0.dtype))
    return _metrics(stats)


def arm_kernel(p, n_steps: int):
    """``peers_higher._arm_kernel``'s loop on ``ARM_PARAMS`` rows, each ``[n]``."""
    import jax
    import jax.numpy as jnp

    from boundjax.engine.fastmath import poly_sincos

    m1, m2, l1, lc1, lc2, I1, I2, a, alpha, beta, g_low, K, q = p[:13]
    ref = (p[13:17], p[17:21])  # (amplitude, omega, phase, offset) per joint
    dis = (p[21:25], p[25:29])
    q1, q2, w1, w2, h, x_max = p[29:]
    k22, k12 = m2 * lc2 * lc2 + I2, m2 * l1 * lc2
    k11 = m1 * lc1 * lc1 + m2 * l1 * l1 + I1 + k22
    ga, gb = (m1 * lc1 + m2 * l1) * a, m2 * lc2 * a

    def dist(t):
        return [o + A * poly_sincos(w * t + ph)[0] for A, w, ph, o in dis]

    def rate(ys, v):
        (s1, c1), (s2, c2) = poly_sincos(ys[0]), poly_sincos(ys[1])
        c12 = c1 * c2 - s1 * s2
        M11, M12 = k11 + 2 * k12 * c2, k22 + k12 * c2
        inv = 1 / (M11 * k22 - M12 * M12)
        hh = -k12 * s2
        r1 = v[0] - (hh * ys[3] * (2 * ys[2] + ys[3]) + ga * c1 + gb * c12)
        r2 = v[1] - (-hh * ys[2] * ys[2] + gb * c12)
        return ys[2], ys[3], (k22 * r1 - M12 * r2) * inv, (M11 * r2 - M12 * r1) * inv

    def sample(carry, k):
        ys, stats, d_now = carry
        t = k * h
        e, sv = [], []
        for j, (A, w, ph, o) in enumerate(ref):
            sz, cz = poly_sincos(w * t + ph)
            e.append(ys[j] - (o + A * sz))
            sv.append(beta * e[j] + (ys[j + 2] - A * w * cz))
        r = jnp.sqrt(sv[0] * sv[0] + sv[1] * sv[1])
        ratio = jnp.where(r > 0, jnp.tanh(q * r) / jnp.where(r > 0, r, 1.0), q)
        u = [-(alpha * r + K) / g_low * ratio * s for s in sv]
        e_norm = jnp.sqrt(e[0] * e[0] + e[1] * e[1])
        stats = _count(stats, e_norm, jnp.sqrt(u[0] * u[0] + u[1] * u[1]))
        d_half, d_end = dist(t + 0.5 * h), dist(t + h)
        v = [[u[j] + d[j] for j in range(2)] for d in (d_now, d_half, d_end)]
        new = _rk4(rate, ys, h, *v)
        ys, div = _frozen(ys, new, u, x_max, stats[-1])
        return (ys, (*stats[:-1], div), d_end), None

    z = jnp.zeros_like(q1)
    stats = (z, z, z, z, z, jnp.zeros(q1.shape, bool))
    carry = ([q1, q2, w1, w2], stats, dist(z))
    (_, stats, _), _ = jax.lax.scan(sample, carry, jnp.arange(n_steps, dtype=q1.dtype))
    return _metrics(stats)


KERNELS = {"motor": motor_kernel, "arm": arm_kernel}


def _run(compiled, placed):
    import jax

    return jax.block_until_ready(compiled(placed))


def main(argv=None) -> list:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--plants", nargs="+", default=["motor", "arm"], choices=list(KERNELS))
    ap.add_argument("--rows", type=int, default=40960)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    ap.add_argument("--sub-rows", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    W.setup_jax(devices=os.cpu_count() or 1)
    import jax
    import minimal as MN  # it loads Numba (the benchmarks' extra): the kernels need none

    rows = []
    for plant in args.plants:
        draw, _, run_numba, params = P.PLANTS[plant]
        for dtype in args.dtypes:
            p = draw(args.rows, dtype)
            packed = P.pack(p, params)
            if packed.shape[1] % (len(jax.devices()) * args.sub_rows):
                raise SystemExit("--rows must be a multiple of devices x --sub-rows")
            compiled, placed = MN.build(packed, args.steps, args.sub_rows, KERNELS[plant])
            engine, _ = H.engine(p, args.steps, dtype, plant=plant)
            engine_all, _ = H.engine(p, args.steps, dtype, plant=plant, columns=())
            run_numba(P.pack(draw(2, dtype), params), 2)  # compile
            got = jax.device_get(compiled(placed))
            names = ("mae", "rmse", "max_abs_e", "peak_u", "diverged")
            want = run_numba(packed, args.steps)
            P.agree(dict(zip(names, got, strict=True)), want, dtype, f"{plant}: minimal")
            calls = {
                "engine": engine,
                "engine_all": engine_all,
                "minimal": functools.partial(_run, compiled, placed),
                "numba": functools.partial(run_numba, packed, args.steps),
            }
            best = W.interleaved_best(calls, args.repeats)
            rate = {k: args.rows * args.steps / v for k, v in best.items()}
            rows.append({
                "plant": plant, "dtype": dtype,
                **{f"{k}_Msteps_per_s": v / 1e6 for k, v in rate.items()},
                "engine_vs_numba": rate["engine"] / rate["numba"],
                "minimal_vs_numba": rate["minimal"] / rate["numba"],
                "engine_vs_minimal": rate["engine"] / rate["minimal"],
                "engine_all_vs_engine": rate["engine_all"] / rate["engine"],
            })  # fmt: skip
    W.print_timed(f"{args.rows} rows x {args.steps} steps", rows, args.repeats)
    return rows


if __name__ == "__main__":
    main()
