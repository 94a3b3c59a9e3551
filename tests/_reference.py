"""Independent references for the tests: a matrix exponential and plain NumPy loops."""

import math

import numpy as np


def expm(A):
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices)."""
    A = np.asarray(A, float)
    j = max(0, int(math.ceil(math.log2(max(np.abs(A).sum(1).max(), 1e-300)))) + 1)
    X = A / 2**j
    E, term = np.eye(len(A)), np.eye(len(A))
    for k in range(1, 30):
        term = term @ X / k
        E = E + term
    for _ in range(j):
        E = E @ E
    return E


def zoh(A, B, Ts):
    """Exact zero-order-hold discretisation: (Phi, Gamma) with x+ = Phi x + Gamma u."""
    n = len(A)
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A, B
    E = expm(M * Ts)
    return E[:n, :n], E[:n, n]


def example1_euler(n_steps, Ts=1e-3, alpha=20.0, K=5.0, x0=math.pi / 3, q=None):
    """Example 1, sampled data, one forward-Euler step per sample: a plain Python loop.

    Returns arrays t, x, e, u (one entry per sample t_k = k Ts, k < n_steps).
    """
    x = x0
    ts, xs, es, us = [], [], [], []
    for k in range(n_steps):
        t = k * Ts
        e = x - math.sin(t)
        sigma = math.tanh(q * e) if q is not None else float(np.sign(e))
        u = -(alpha * abs(e) + K) * sigma
        f = 1 + math.sin(x) ** 2 + 1 / (1 + math.cos(t) ** 2)
        g = 2 / (1 + math.sin(t) ** 2)
        ts.append(t), xs.append(x), es.append(e), us.append(u)
        x = x + Ts * (f + g * (u + math.cos(t)))
    return tuple(np.array(a) for a in (ts, xs, es, us))


# --- sampled-data bounds laws of any order, and the MIMO unit-vector law -----------------
#
# Written from the equations (the paper's law, the sampled-data convention of DESIGN.md),
# not from boundjax: at t_k = k Ts the law reads x(t_k) and x_d(t_k), computes u_k and holds
# it over [t_k, t_k + Ts); one RK4 step per sample, with d(t) evaluated at the stage times
# t_k, t_k + Ts/2, t_k + Ts/2, t_k + Ts. Metrics over the samples k < n_steps (the error at
# t_k, before the k-th update). Everything is float64 and vectorised over a batch axis B.


def _rk4(rate, x, t, h):
    k1 = rate(x, t)
    k2 = rate(x + (h / 2) * k1, t + h / 2)
    k3 = rate(x + (h / 2) * k2, t + h / 2)
    k4 = rate(x + h * k3, t + h)
    return x + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)


def _euler(rate, x, t, h):
    return x + h * rate(x, t)


_STEPS = {"rk4": _rk4, "euler": _euler}


def _surface_coeffs(coeffs, order):
    c = np.asarray(coeffs, float)
    if c.shape[-1] != order or np.any(c[..., -1] != 1.0):
        raise ValueError(
            f"coeffs = {c.tolist()!r} is invalid; accepted: {order} numbers c_0..c_{order - 1}"
            f" with c_{order - 1} = 1"
        )
    return c


def bound_loop_n(
    f, g, order, x0, Ts, n_steps, alpha, K, g_low, coeffs, sigma, xd_derivs, d, integrator="rk4"
):
    """The n-th order SISO bounds law, sampled data, for a batch of B trajectories.

    Plant: x = [y, y', ..., y^(n-1)], y^(n) = f(x, t) + g(x, t) (u + d(t)).
    Law:   s = sum_{i<n} c_i (x_i - x_d^(i)),  c_{n-1} = 1,
           u = -(alpha |s| + K) / g_low * sigma(s), held over each sample.

    Args:
        f, g: ``(x [B, n], t) -> [B]`` (NumPy).
        order: n.
        x0: ``[B, n]`` (or ``[n]``: B = 1).
        Ts: the sample time (also the RK4 step).
        alpha, K, g_low: scalars or ``[B]``.
        coeffs: ``[n]`` or ``[B, n]``, c_0..c_{n-1} with c_{n-1} = 1.
        sigma: ``s [B] -> [B]``, e.g. ``lambda s: np.tanh(q * s)`` or ``np.sign``.
        xd_derivs: ``t -> [n]`` or ``[B, n]``: x_d(t), x_d'(t), ..., x_d^(n-1)(t).
        d: ``t -> scalar`` or ``[B]``, the input disturbance.
        integrator: "rk4" (one step per sample) or "euler".

    Returns a dict: ``t [T]``, ``e``, ``u``, ``s`` ``[T, B]`` (T = n_steps; e = x_0 - x_d at
    t_k before the k-th update), ``x [T + 1, B, n]``, and the metrics ``[B]``:
    mae = mean |e|, max_abs_e = max |e|, rmse = sqrt(mean e^2), peak_u = max |u|.
    """
    x = np.array(x0, float).reshape(-1, order)
    c = _surface_coeffs(coeffs, order)
    step = _STEPS[integrator]
    B = x.shape[0]

    def rate(x, t, u):
        v = u + np.broadcast_to(d(t), (B,))
        return np.concatenate([x[:, 1:], (f(x, t) + g(x, t) * v)[:, None]], axis=1)

    ts, es, us, ss, xs = [], [], [], [], [x]
    for k in range(n_steps):
        t = k * Ts
        err = x - np.broadcast_to(xd_derivs(t), (B, order))
        s = np.sum(c * err, axis=-1)
        u = -(alpha * np.abs(s) + K) / g_low * sigma(s)
        ts.append(t), es.append(err[:, 0]), us.append(u), ss.append(s)
        x = step(lambda xx, tt, u=u: rate(xx, tt, u), x, t, Ts)
        xs.append(x)
    e, u, s = np.array(es), np.array(us), np.array(ss)
    return {
        "t": np.array(ts), "e": e, "u": u, "s": s, "x": np.array(xs),
        "mae": np.abs(e).mean(0), "max_abs_e": np.abs(e).max(0),
        "rmse": np.sqrt((e * e).mean(0)), "peak_u": np.abs(u).max(0),
    }  # fmt: skip


def unit_vector_loop(
    F, G, m, order, x0, Ts, n_steps, alpha, K, g_low, coeffs, sigma, xd_derivs, d, integrator="rk4",
    law="unit_vector",
):  # fmt: skip
    """The MIMO unit-vector bounds law, sampled data, for a batch of B trajectories
    (``law = "componentwise"``: u_i = -(alpha |s_i| + K_i) / g_low_i sigma(s_i), with
    ``sigma`` a function of s, K and g_low numbers or ``[m]``).

    Plant: m outputs, order n each, x stacked by derivative, x[k m + i] = y_i^(k);
           y^(n) = F(x, t) + G(x, t) (u + d(t)),  F: [m], G: [m, m].
    Law:   s_i = sum_{k<n} c_k (y_i^(k) - x_{d,i}^(k)),  c_{n-1} = 1,
           u = -(alpha ||s|| + K) / g_low * sigma(||s||) s / ||s||   (0 at s = 0),
           held over each sample.

    Args:
        F: ``(x [B, n m], t) -> [B, m]``; G: ``(x, t) -> [B, m, m]`` (NumPy).
        m, order: inputs and order per output.
        x0: ``[B, n m]`` (or ``[n m]``: B = 1).
        sigma: ``r [B] -> [B]`` of the norm r = ||s|| >= 0: ``lambda r: np.tanh(q * r)``
            (the smoothed law), or ``np.ones_like`` (the unit vector s / ||s|| itself).
        xd_derivs: ``t -> [n, m]`` or ``[B, n, m]``: row k is x_d^(k)(t) per channel.
        d: ``t -> [m]`` or ``[B, m]``.
        alpha, K, g_low, coeffs, Ts, n_steps, integrator: as in ``bound_loop_n``.

    Returns a dict: ``t [T]``, ``e``, ``u``, ``s`` ``[T, B, m]``, ``x [T + 1, B, n m]``, and
    the metrics ``[B]`` on Euclidean norms: mae = mean ||e||_2, max_abs_e = max ||e||_2,
    rmse = sqrt(mean ||e||_2^2), peak_u = max ||u||_2.
    """
    n = order
    x = np.array(x0, float).reshape(-1, n * m)
    c = _surface_coeffs(coeffs, n)
    step = _STEPS[integrator]
    B = x.shape[0]
    c = np.broadcast_to(c, (B, n))

    def rate(x, t, u):
        v = u + np.broadcast_to(d(t), (B, m))
        acc = F(x, t) + np.einsum("bij,bj->bi", G(x, t), v)
        return np.concatenate([x[:, m:], acc], axis=1)

    ts, es, us, ss, xs = [], [], [], [], [x]
    for k in range(n_steps):
        t = k * Ts
        err = x.reshape(B, n, m) - np.broadcast_to(xd_derivs(t), (B, n, m))
        s = np.einsum("bk,bki->bi", c, err)
        if law == "componentwise":
            u = -(alpha * np.abs(s) + K) / np.asarray(g_low) * sigma(s)
        else:
            r = np.linalg.norm(s, axis=-1)
            safe = np.where(r > 0, r, 1.0)
            direction = np.where((r > 0)[:, None], s / safe[:, None], 0.0)
            u = (-(alpha * r + K) / g_low * sigma(r))[:, None] * direction
        ts.append(t), es.append(err[:, 0]), us.append(u), ss.append(s)
        x = step(lambda xx, tt, u=u: rate(xx, tt, u), x, t, Ts)
        xs.append(x)
    e, u, s = np.array(es), np.array(us), np.array(ss)
    en, un = np.linalg.norm(e, axis=-1), np.linalg.norm(u, axis=-1)
    return {
        "t": np.array(ts), "e": e, "u": u, "s": s, "x": np.array(xs),
        "mae": en.mean(0), "max_abs_e": en.max(0),
        "rmse": np.sqrt((en * en).mean(0)), "peak_u": un.max(0),
    }  # fmt: skip


def arm_lagrange(m2=1.0, m1=1.0, l1=1.0, lc1=0.5, lc2=0.5, I1=1.0, I2=1.0, a=9.8):
    """(F, G) of the planar elbow arm, ``x [B, 4] -> [B, 2], [B, 2, 2]``, from Lagrange's
    equations written here (Spong, Hutchinson and Vidyasagar, Section 7.4; defaults the
    Acrobot's links): M q'' + C q' + grav = u + d, so G = M^-1, F = -M^-1 (C q' + grav).
    For ``unit_vector_loop``, independent of the engine's arm."""

    def parts(x):
        q1, q2, w1, w2 = x.T
        c2, h = np.cos(q2), -m2 * l1 * lc2 * np.sin(q2)
        M = np.empty((len(x), 2, 2))
        M[:, 0, 0] = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + I1 + I2
        M[:, 0, 1] = M[:, 1, 0] = m2 * (lc2**2 + l1 * lc2 * c2) + I2
        M[:, 1, 1] = m2 * lc2**2 + I2
        Cq = np.stack([h * w2 * w1 + h * (w1 + w2) * w2, -h * w1 * w1], axis=-1)
        g2 = m2 * lc2 * a * np.cos(q1 + q2)
        grav = np.stack([(m1 * lc1 + m2 * l1) * a * np.cos(q1) + g2, g2], axis=-1)
        Minv = np.linalg.inv(M)
        return -np.einsum("bij,bj->bi", Minv, Cq + grav), Minv

    return (lambda x, t: parts(x)[0]), (lambda x, t: parts(x)[1])
