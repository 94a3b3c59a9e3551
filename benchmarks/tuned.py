"""The strong peer: a hand-tuned Numba kernel of the reference workload (``workload.py``).

The same trajectories and the same per-sample work as ``boundjax.rollout`` on the
reference spec: RK4 with d(t) at the stages, the zero-order-hold bound law with tanh, the
frozen state after divergence, and every metric the engine accumulates (errors, band
times, chattering, peak, energy, divergence) plus the assumption flags' maxima (|f|,
g, |d|, |x2|, |x_d'|, |x_d''|) at the sample. Written the way one writes such a kernel
by hand for a SIMD CPU:

  * rows in chunks of ``W`` (the SIMD width: 16 float32 / 8 float64 lanes in AVX-512);
    the time loop runs outside and a branch-free loop over the W lanes inside, so LLVM
    vectorizes one chunk's step across its lanes; ``prange`` over chunks uses the cores;
  * sin/cos as the engine's range-reduced polynomials (one reduction for a sin/cos pair),
    tanh as a polynomial (|x| < 0.625) or 1 - 2 / (exp(2|x|) + 1) with a polynomial exp
    and an exact 2^n from selects: no libm call, so nothing breaks the vector loop;
  * multiply-adds contracted into FMAs (``fastmath={"contract"}``, as XLA:CPU contracts
    the engine's; nothing else of fast math: no reassociation, NaN and inf kept): 1.29x
    the rate of the same kernel without them in float32, 1.41x in float64;
  * loop invariants hoisted (1/(mc + m), m/(mc + m), m l/(mc + m), 1/g_low), one division
    per RK4 stage, d(t + h/2) shared by stages 2 and 3, d(t + h) carried to the next step
    as its d(t), a reference that every row shares evaluated once per step (as the engine
    does: 6 sin/cos per row and step, the roofline's least work); no sensor noise (the
    workload has none, which ``workload.params`` checks).

``run_tuned(p, n_steps)`` returns the ``workload`` metric dict plus the other metrics
(``EXTRA``), so its agreement with boundjax can be checked on all of them.
"""

from __future__ import annotations

import enum
import functools
import math
import os
import sys

import numpy as np
import workload as W

from boundjax.engine import fastmath


def _prefer_512_bit() -> None:
    """Let LLVM use 512-bit vectors (numba's host target defaults to 256-bit ones on this
    CPU, as XLA:CPU does; the engine is compiled with 512 too: see engine.batching).
    Must run before numba compiles anything; an explicit NUMBA_CPU_FEATURES wins."""
    if "NUMBA_CPU_FEATURES" in os.environ:
        return
    import llvmlite.binding as llvm

    features = llvm.get_host_cpu_features()
    if features.get("avx512f"):
        os.environ["NUMBA_CPU_FEATURES"] = features.flatten() + ",-prefer-256-bit"
        if "numba" in sys.modules:
            sys.modules["numba"].core.config.reload_config()


_prefer_512_bit()

EXTRA = ("me", "tv_u", "peak_u", "energy", "max_abs_f", "min_g", "max_g", "max_abs_d",
         "max_abs_x2", "entry_time")  # fmt: skip
OUT = ("mae", "rmse", "max_abs_e", "diverged", "n_samples", *EXTRA)
PARAMS = (*W.PARAM_ORDER, "band", "transient")
LANES = {"float32": 16, "float64": 16}  # >= 16: LLVM does not vectorize shorter loops

# Cephes tanh (|x| < 0.625) and exp coefficients; float32 and float64 sets.
TANH32 = (-5.70498872745e-3, 2.06390887954e-2, -5.37397155531e-2, 1.33314422036e-1,
          -3.33332819422e-1)  # fmt: skip
TANH64_P = (-9.64399179425052238628e-1, -9.92877231001918586564e1, -1.61468768441708447952e3)
TANH64_Q = (1.0, 1.12811678491632931402e2, 2.23548839060100448583e3, 4.84406305325125486048e3)
EXP32 = (1.9875691500e-4, 1.3981999507e-3, 8.3334519073e-3, 4.1665795894e-2,
         1.6666665459e-1, 5.0000001201e-1)  # fmt: skip
EXP64_P = (1.26177193074810590878e-4, 3.02994407707441961300e-2, 9.99999999999999999910e-1)
EXP64_Q = (3.00198505138664455042e-6, 2.52448340349684104192e-3, 2.27265548208155028766e-1,
           2.00000000000000000009e0)  # fmt: skip
LN2 = {"float32": (0.693359375, -2.12194440e-4),
       "float64": (6.93145751953125e-1, 1.42860682030941723212e-6)}  # fmt: skip


def pack(p: dict) -> np.ndarray:
    """``[len(PARAMS), B]`` in the run's dtype (outside the timed call)."""
    return np.ascontiguousarray(np.stack([p[k] for k in PARAMS]))


def params(scn, dtype) -> dict:
    """``workload.params`` plus the band and transient (per row)."""
    p = W.params(scn, dtype)
    B = p["Ts"].shape[0]
    for k in ("band", "transient"):
        p[k] = np.broadcast_to(np.asarray(getattr(scn, k), np.float64), (B,)).astype(dtype)
    return p


# Numba's options for every function of the kernel: NumPy's error model (no exception
# checks in the vector loop) and multiply-adds contracted (the module doc).
NJIT = {"error_model": "numpy", "fastmath": {"contract"}}


@functools.cache
def _horner(coefs: tuple):
    """A numba function evaluating the polynomial ``coefs`` (highest degree first) at z."""
    import numba

    body = "".join(f"    p = p * z + C{i}\n" for i in range(1, len(coefs)))
    src = "def h(z):\n    p = C0\n" + body
    env = {f"C{i}": c for i, c in enumerate(coefs)}
    exec(src + "    return p\n", env)
    return numba.njit(inline="always", **NJIT)(env["h"])


@functools.cache
def _math(dtype: str):
    """``(sincos, tanh)`` for one dtype: scalar, inlined, branch-free numba functions."""
    import numba

    F = np.dtype(dtype).type
    f64 = dtype == "float64"
    hs = _horner(tuple(F(c) for c in (fastmath.S64 if f64 else fastmath.S32))[::-1])
    hc = _horner(tuple(F(c) for c in (fastmath.C64 if f64 else fastmath.C32))[::-1])
    P0, P1, P2 = (F(c) for c in (fastmath.P64 if f64 else fastmath.P32))
    two_pi, half, one, two, zero = F(2 / math.pi), F(0.5), F(1), F(2), F(0)
    c1, c2 = (F(c) for c in LN2[dtype])
    log2e = F(1 / math.log(2))
    big = F(22.0 if f64 else 9.0)  # tanh(big) == 1 in the dtype
    small = F(0.625)
    I = np.int64 if f64 else np.int32  # noqa: E741
    pw = tuple(F(2.0 ** (2**i)) for i in range(6))  # 2^n for n < 64 from n's bits
    if f64:
        ep, eq = _horner(tuple(map(F, EXP64_P))), _horner(tuple(map(F, EXP64_Q)))
        tp, tq = _horner(tuple(map(F, TANH64_P))), _horner(tuple(map(F, TANH64_Q)))
    else:
        e32, t32 = _horner(tuple(map(F, EXP32))), _horner(tuple(map(F, TANH32)))
    jit = numba.njit(inline="always", **NJIT)

    @jit
    def sincos(x):
        k = np.rint(x * two_pi)
        r = ((x - k * P0) - k * P1) - k * P2
        z = r * r
        s = r + r * z * hs(z)
        c = one - half * z + z * z * hc(z)
        q = I(k) if k - k == zero else I(0)  # non-finite: quadrant 0, result NaN
        swap = (q & 1) == 1
        sn = c if swap else s
        cs = s if swap else c
        return (-sn if (q & 2) == 2 else sn), (-cs if ((q + 1) & 2) == 2 else cs)

    @jit
    def exp_pos(y):  # exp(y), 0 <= y <= 2 big: Cody-Waite by ln 2, 2^n from selects
        n = np.rint(y * log2e)
        r = (y - n * c1) - n * c2
        if f64:
            rr = r * r
            px = r * ep(rr)
            e = one + two * px / (eq(rr) - px)
        else:
            e = (e32(r) * r) * r + r + one
        ni = I(n)
        s = one
        s *= pw[0] if ni & 1 else one
        s *= pw[1] if ni & 2 else one
        s *= pw[2] if ni & 4 else one
        s *= pw[3] if ni & 8 else one
        s *= pw[4] if ni & 16 else one
        s *= pw[5] if ni & 32 else one
        return e * s

    @jit
    def tanh(x):
        ax = min(abs(x), big)
        z = ax * ax
        lo = ax + ax * z * (tp(z) / tq(z)) if f64 else ax + ax * z * t32(z)
        hi = one - two / (exp_pos(two * ax) + one)
        t = lo if ax < small else hi
        t = t if x == x else x  # NaN stays NaN
        return -t if x < zero else t

    return sincos, tanh


# Accumulator rows (per lane): the engine's metrics.Accumulator, in this order.
ACC = ("n", "sum_abs_e", "sum_e", "sum_e2", "max_e", "min_e", "e_last", "t_first_in",
       "t_last_out", "u_prev", "tv_u", "sign_changes", "peak_u", "energy", "diverged",
       "max_abs_f", "min_g", "max_g", "max_abs_d", "max_abs_x2",
       "max_abs_xd1", "max_abs_xd2")  # fmt: skip
ACC_INIT = {"max_e": -np.inf, "min_e": np.inf, "t_first_in": np.inf, "t_last_out": -np.inf,
            "u_prev": np.nan, "min_g": np.inf, "max_g": -np.inf}  # fmt: skip
A = enum.IntEnum("A", {k: i for i, k in enumerate(ACC)})  # numba reads members as constants
X = enum.IntEnum("X", {k: i for i, k in enumerate(PARAMS)})


@functools.cache
def _lane_step(dtype: str):
    """One lane's sample k: reads Q[:, j] and the state, updates acc[:, j] and the state."""
    import numba

    sincos, tanh = _math(dtype)
    F = np.dtype(dtype).type
    zero, one, two, six, four_thirds = F(0), F(1), F(2), F(6), F(4.0 / 3.0)
    jit = numba.njit(inline="always", **NJIT)

    @jit
    def slope(th, om, v, l, a, m_mt, ml_mt, imt):  # noqa: E741  (the paper's l)
        """(theta', omega', f, g) of the cart-pole: one sin/cos and one division."""
        s, c = sincos(th)
        inv = one / (l * (four_thirds - m_mt * (c * c)))
        f = (a * s - ml_mt * (om * om) * c * s) * inv
        g = c * imt * inv
        return f + g * v, f, g

    @jit
    def dist(Q, j, t):
        return Q[X.d_offset, j] + Q[X.d_amp, j] * sincos(Q[X.d_omega, j] * t + Q[X.d_phase, j])[0]

    @jit
    def rk4(Q, j, th, om, u, t, h, inv, d1):
        """The RK4 step and what the plant saw over its four stages, as the engine's flags
        need it: max |f|, min g, max g, max |d|, max |x2|; and d(t + h), the next step's
        d(t). ``d1``: d(t), the previous step's d(t + h)."""
        l, a, m_mt, ml_mt, imt = Q[X.l, j], Q[X.a, j], inv[0, j], inv[1, j], inv[2, j]  # noqa: E741
        h2 = h / two
        d2, d4 = dist(Q, j, t + h2), dist(Q, j, t + h)
        b1, f1, g1 = slope(th, om, u + d1, l, a, m_mt, ml_mt, imt)
        a2 = om + h2 * b1
        b2, f2, g2 = slope(th + h2 * om, a2, u + d2, l, a, m_mt, ml_mt, imt)
        a3 = om + h2 * b2
        b3, f3, g3 = slope(th + h2 * a2, a3, u + d2, l, a, m_mt, ml_mt, imt)
        a4 = om + h * b3
        b4, f4, g4 = slope(th + h * a3, a4, u + d4, l, a, m_mt, ml_mt, imt)
        th_n = th + h * ((om + two * a2 + two * a3 + a4) / six)
        om_n = om + h * ((b1 + two * b2 + two * b3 + b4) / six)
        f_abs = max(max(abs(f1), abs(f2)), max(abs(f3), abs(f4)))
        g_lo, g_hi = min(min(g1, g2), min(g3, g4)), max(max(g1, g2), max(g3, g4))
        d_abs = max(max(abs(d1), abs(d2)), abs(d4))
        x2_abs = max(max(abs(om), abs(a2)), max(abs(a3), abs(a4)))
        return th_n, om_n, f_abs, g_lo, g_hi, d_abs, x2_abs, d4

    @jit
    def reference(Q, j, kf):
        """sin and cos of the reference's phase at t = k Ts, for lane j."""
        return sincos(Q[X.xd_omega, j] * (kf * Q[X.Ts, j]) + Q[X.xd_phase, j])

    @jit
    def step(Q, acc, st, inv, j, kf, xs, xc):
        """``xs, xc``: ``reference(Q, j, kf)``, which the caller evaluates once per step
        where every lane has the same reference and Ts."""
        th, om, Ts = st[0, j], st[1, j], Q[X.Ts, j]
        t = kf * Ts
        xa, xw = Q[X.xd_amp, j], Q[X.xd_omega, j]
        e = th - (Q[X.xd_offset, j] + xa * xs)
        xd1 = xa * (xc * xw)
        sv = (om - xd1) + Q[X.beta, j] * e
        u = -(Q[X.alpha, j] * abs(sv) + Q[X.K, j]) * inv[3, j] * tanh(Q[X.q, j] * sv)
        th_n, om_n, f, g_lo, g_hi, d, x2, st[2, j] = rk4(Q, j, th, om, u, t, Ts, inv, st[2, j])
        xd2 = -xa * (xs * xw) * xw
        _account(acc, j, t, Ts, e, u, f, g_lo, g_hi, d, x2, xd1, xd2, Q, th_n, om_n)
        live = acc[A.diverged, j] == zero
        st[0, j] = th_n if live else th
        st[1, j] = om_n if live else om

    _account = _accountant(dtype)
    return step, reference, dist


@functools.cache
def _accountant(dtype: str):
    """``account(acc, j, ...)``: metrics.update and mark_diverged for lane j, branch-free."""
    import numba

    F = np.dtype(dtype).type
    zero, one = F(0), F(1)

    @numba.njit(inline="always", **NJIT)
    def account(acc, j, t, Ts, e, u, f, g_lo, g_hi, d, x2, xd1, xd2, Q, th_n, om_n):
        live = acc[A.diverged, j] == zero
        w = one if live else zero
        ae = abs(e)
        acc[A.n, j] += w
        acc[A.sum_abs_e, j] += w * ae
        acc[A.sum_e, j] += w * e
        acc[A.sum_e2, j] += w * e * e
        acc[A.max_e, j] = max(acc[A.max_e, j], e) if live else acc[A.max_e, j]
        acc[A.min_e, j] = min(acc[A.min_e, j], e) if live else acc[A.min_e, j]
        acc[A.e_last, j] = e if live else acc[A.e_last, j]
        inside = ae <= Q[X.band, j]
        tf = acc[A.t_first_in, j]
        acc[A.t_first_in, j] = min(tf, t) if live & inside else tf
        acc[A.t_last_out, j] = t if live & (not inside) else acc[A.t_last_out, j]
        up = acc[A.u_prev, j]
        counted = live & (t >= Q[X.transient, j])
        chatter = counted & (up == up)
        acc[A.tv_u, j] += abs(u - up) if chatter else zero
        acc[A.sign_changes, j] += one if chatter & (u * up < zero) else zero
        acc[A.u_prev, j] = u if counted else up
        acc[A.peak_u, j] = max(acc[A.peak_u, j], abs(u)) if live else acc[A.peak_u, j]
        acc[A.energy, j] += w * u * u * Ts
        acc[A.max_abs_f, j] = max(acc[A.max_abs_f, j], abs(f)) if live else acc[A.max_abs_f, j]
        acc[A.max_g, j] = max(acc[A.max_g, j], g_hi) if live else acc[A.max_g, j]
        acc[A.max_abs_d, j] = max(acc[A.max_abs_d, j], abs(d)) if live else acc[A.max_abs_d, j]
        acc[A.max_abs_x2, j] = max(acc[A.max_abs_x2, j], abs(x2)) if live else acc[A.max_abs_x2, j]
        m1, m2 = acc[A.max_abs_xd1, j], acc[A.max_abs_xd2, j]
        acc[A.max_abs_xd1, j] = max(m1, abs(xd1)) if live else m1
        acc[A.max_abs_xd2, j] = max(m2, abs(xd2)) if live else m2
        acc[A.min_g, j] = min(acc[A.min_g, j], g_lo) if live else acc[A.min_g, j]
        xm = Q[X.x_max, j]
        ok = (th_n - th_n == zero) & (om_n - om_n == zero) & (u - u == zero)  # finite
        ok = ok & (abs(th_n) <= xm) & (abs(om_n) <= xm)
        acc[A.diverged, j] = zero if live & ok else one

    return account


# What the reference's sin/cos reads: where these rows are the same in every row, the kernel
# evaluates it once per step, as the engine does with leaves every row shares.
REFERENCE = ("Ts", "xd_omega", "xd_phase")


@functools.cache
def _kernel(dtype: str, shared_reference: bool):
    """``kernel(P, n_steps, acc_out)``: ``P: [len(PARAMS), B]`` with B a multiple of
    ``LANES[dtype]``; writes the accumulators ``[len(ACC), B]``. ``shared_reference``: P's
    ``REFERENCE`` rows hold one value each."""
    import numba

    F = np.dtype(dtype).type
    Wn = LANES[dtype]
    step, reference, dist = _lane_step(dtype)
    init = np.array([ACC_INIT.get(k, 0.0) for k in ACC], dtype)

    @numba.njit(parallel=True, **NJIT)
    def kernel(P, n_steps, acc_out):
        for chunk in numba.prange(P.shape[1] // Wn):
            lo = chunk * Wn
            Q = np.ascontiguousarray(P[:, lo : lo + Wn])  # the chunk's parameters [n, W]
            acc = np.empty((init.shape[0], Wn), P.dtype)
            st = np.empty((3, Wn), P.dtype)  # theta, theta', d(t)
            inv = np.empty((4, Wn), P.dtype)  # hoisted: m/mt, m l/mt, 1/mt, 1/g_low
            for j in range(Wn):
                acc[:, j] = init
                st[0, j], st[1, j] = Q[X.theta0, j], Q[X.omega0, j]
                st[2, j] = dist(Q, j, F(0))
                mt = Q[X.mc, j] + Q[X.m, j]
                inv[0, j] = Q[X.m, j] / mt
                inv[1, j] = Q[X.m, j] * Q[X.l, j] / mt
                inv[2, j] = F(1) / mt
                inv[3, j] = F(1) / Q[X.g_low, j]
            for k in range(n_steps):
                kf = F(k)
                xs, xc = reference(Q, 0, kf)
                for j in range(Wn):  # branch-free: LLVM vectorizes across the W lanes
                    if not shared_reference:
                        xs, xc = reference(Q, j, kf)
                    step(Q, acc, st, inv, j, kf, xs, xc)
            acc_out[:, lo : lo + Wn] = acc

    return kernel


def run_tuned(p: dict | np.ndarray, n_steps: int) -> dict:
    """The hand-tuned kernel on ``params`` (or ``pack`` output): the metric dict."""
    P = pack(p) if isinstance(p, dict) else p
    B = P.shape[1]
    Wn = LANES[P.dtype.name]
    Bp = -(-B // Wn) * Wn
    if Bp != B:  # pad to whole chunks by repeating the last row
        P = np.ascontiguousarray(np.concatenate([P, np.repeat(P[:, -1:], Bp - B, 1)], 1))
    acc = np.empty((len(ACC), Bp), P.dtype)
    shared = all(np.all(P[X[k]] == P[X[k], 0]) for k in REFERENCE)
    _kernel(P.dtype.name, bool(shared))(P, n_steps, acc)
    a = {k: acc[i, :B] for i, k in enumerate(ACC)}
    n = np.maximum(a["n"], 1)
    return {
        "mae": a["sum_abs_e"] / n, "rmse": np.sqrt(a["sum_e2"] / n),
        "max_abs_e": np.maximum(a["max_e"], -a["min_e"]), "diverged": a["diverged"] != 0,
        "n_samples": a["n"], "me": a["sum_e"] / n, "tv_u": a["tv_u"], "peak_u": a["peak_u"],
        "energy": a["energy"], "max_abs_f": a["max_abs_f"], "min_g": a["min_g"],
        "max_g": a["max_g"], "max_abs_d": a["max_abs_d"], "max_abs_x2": a["max_abs_x2"],
        "entry_time": a["t_first_in"],
    }  # fmt: skip


def compile_s(dtype: str) -> float:
    """Seconds for the kernel's first-call compile for ``dtype``."""
    import time

    P = pack(params(W.draw(2, 2)[2], dtype))
    t0 = time.perf_counter()
    run_tuned(P, 2)
    return time.perf_counter() - t0
