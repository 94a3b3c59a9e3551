"""Bounds-based tracking of plants with m inputs: the unit-vector and componentwise laws.

Plant (``inputs = m``, ``order = r``: every output of relative degree r):

    y^(r) = F(x, t) + G(x, t) (u + d(t)),     F: [m],  G: [m, m]

with the state stacked by derivative, ``x[k m + i] = y_i^(k)`` (m = 1 is the SISO
layout). Each channel has the SISO surface, s_i = sum_{k<r} c_k e_i^(k) with
c_{r-1} = 1, e_i = y_i - x_{d,i}, and c from beta as (d/dt + beta)^(r-1) by default.

    law = "unit_vector":    u = -(alpha ||s|| + K) / g_low * sigma(||s||) s / ||s||
    law = "componentwise":  u_i = -(alpha |s_i| + K_i) / g_low_i * sigma(s_i)

sigma is the SISO switching function (sign, tanh(q .), sat(. / phi)); applied to the norm
r = ||s|| >= 0 it gives the unit vector s / r (sign), tanh(q r) s / r and s / max(r, phi)
(sat), each 0 at s = 0. The theorems are in ``UnitVectorController`` and
``componentwise_gain``; ``controllers.required_gain`` is the unit-vector law's K.
"""

from __future__ import annotations

from typing import Any, ClassVar

import jax.numpy as jnp
import numpy as np

from boundjax.engine.controllers import BoundController, required_gain
from boundjax.engine.plants import f_and_g
from boundjax.engine.pytree import pytree_dataclass, static
from boundjax.engine.ranges import STATED_NON_NEGATIVE, STATED_POSITIVE, Range

LAWS = ("unit_vector", "componentwise")


def channel_errors(x, ref, m: int, order: int) -> tuple:
    """``e[k][i] = x[k m + i] - x_{d,i}^(k)`` for k < order (``ref[k]``: ``[m]``)."""
    return tuple(tuple(x[k * m + i] - ref[k][i] for i in range(m)) for k in range(order))


def norm2(values) -> Any:
    """The Euclidean norm of a tuple of scalars."""
    return jnp.sqrt(sum(v * v for v in values))


def norm_inf(values) -> Any:
    """The largest magnitude of a tuple of scalars."""
    out = jnp.abs(values[0])
    for v in values[1:]:
        out = jnp.maximum(out, jnp.abs(v))
    return out


def sym_eig_2x2(a, b, c) -> tuple:
    """The eigenvalues (low, high) of the symmetric [[a, b], [b, c]], in closed form."""
    mean, half = 0.5 * (a + c), 0.5 * (a - c)
    root = jnp.sqrt(half * half + b * b)
    return mean - root, mean + root


def g_measures(G) -> tuple:
    """(lambda_min((G + G^T) / 2), ||G||_2^2) of G (``G[i][j]``: an ``[m, m]`` array or
    nested tuples): closed form for m <= 2, ``eigvalsh`` otherwise. The squared norm needs
    one square root less, and its running maximum gives the norm's (a square root is
    monotone)."""
    m = len(G)
    if m == 1:
        return G[0][0], G[0][0] ** 2
    if m == 2:
        low, _ = sym_eig_2x2(G[0][0], 0.5 * (G[0][1] + G[1][0]), G[1][1])
        p = G[0][0] ** 2 + G[1][0] ** 2
        q = G[0][0] * G[0][1] + G[1][0] * G[1][1]
        r = G[0][1] ** 2 + G[1][1] ** 2
        return low, sym_eig_2x2(p, q, r)[1]
    A = jnp.stack([jnp.stack(list(row)) for row in G])
    return jnp.linalg.eigvalsh(0.5 * (A + A.T))[0], jnp.linalg.eigvalsh(A.T @ A)[-1]


class _Multi:
    """What both MIMO laws share: the channel surfaces, the plant measures their bounds
    name, and the sampled loop gain at the nominal state."""

    def _surfaces(self, x, ref) -> tuple:
        m, n = self.inputs, self.order
        es = channel_errors(x, ref, m, n)
        c = self._coefficients()
        return tuple(es[n - 1][i] + sum(c[k] * es[k][i] for k in range(n - 1)) for i in range(m))

    def surface(self, x, ref):
        """s = [s_1..s_m] (``x``: ``[order m]``, ``ref[k]``: x_d^(k), ``[m]``)."""
        return jnp.stack(self._surfaces(x, ref))

    def lyapunov(self, s):
        """V = ||s||^2 / 2."""
        return 0.5 * jnp.sum(s * s, axis=-1)

    def loop_terms(self, plant) -> tuple:
        """(||G||_2, K, g_low) at x = 0, t = 0: the SISO loop gain's terms with ||G|| for
        g, and the channel with the largest K_i / g_low_i for the componentwise law."""
        _, G = f_and_g(plant, jnp.zeros(plant.order * self.inputs), 0.0)
        K = jnp.broadcast_to(jnp.asarray(self.lumped_gain()), (self.inputs,))
        g_low = jnp.broadcast_to(jnp.asarray(self.g_low), (self.inputs,))
        i = jnp.argmax(K / g_low)
        return jnp.sqrt(g_measures(G)[1]), K[i], g_low[i]


@pytree_dataclass
class UnitVectorController(_Multi, BoundController):
    """The unit-vector law: u = -(alpha ||s|| + K) / g_low * sigma(||s||) s / ||s||.

    Theorem (unit vector, order r, m inputs). Let |.| be the Euclidean norm, and along the
    trajectory ||F|| <= fbar, lambda_min((G + G^T) / 2) >= g_low > 0, ||G||_2 <= gbar,
    ||d|| <= eps, ||x_d^(k)|| <= delta_k, ||y^(k)|| <= nu_k (y^(k) = [y_1^(k)..y_m^(k)]).
    Then V = ||s||^2 / 2 satisfies V' <= -2 alpha V (sigma = sign) wherever

        K >= fbar + delta_r + sum_{k <= r-2} |c_k| (nu_{k+1} + delta_{k+1}) + gbar eps,

    the SISO theorem's bound with norms for magnitudes (``controllers.required_gain``).
    Proof: s' = sum_{k<=r-2} c_k e^(k+1) + F - x_d^(r) + G (u + d), so
    s^T s' <= ||s|| (sum |c_k| (nu_{k+1} + delta_{k+1}) + fbar + delta_r + gbar eps)
    + s^T G u, and s^T G u = -(alpha ||s|| + K) / g_low * s^T G s / ||s||
    <= -(alpha ||s||^2 + K ||s||) since s^T G s >= lambda_min ||s||^2 >= g_low ||s||^2.
    For sigma = tanh or sat the same holds outside a boundary layer around s = 0.

    The bounds' names are the SISO law's; every one is stated on norms.
    """

    inputs: int = static(2)

    law: ClassVar[str] = "unit_vector"

    def control(self, state, y, ref, t):
        s = self._surfaces(y, ref)
        r = norm2(s)
        safe = jnp.where(r > 0, r, 1.0)  # sigma(0) = 0: u = 0 at s = 0
        scale = -(self.alpha * r + self.lumped_gain()) * (1.0 / self.g_low)
        scale = scale * self.switching(r) / safe
        return jnp.stack([scale * si for si in s])

    def measure(self, values):
        """A monotone measure of the norm its bounds are stated in (Euclidean): its square,
        whose running maximum needs no square root per sample (``norm_of``)."""
        return sum(v * v for v in values)

    def norm_of(self, measure):
        """The norm from ``measure``."""
        return jnp.sqrt(measure)

    def plant_measures(self, F, G) -> tuple:
        """(||F||^2, lambda_min(sym G), ||G||_2^2): what fbar, g_low and gbar bound, as
        ``plant_values`` turns them into (||F||, lambda_min, ||G||_2)."""
        low, high = g_measures(G)
        return self.measure(tuple(F[i] for i in range(self.inputs))), low, high

    def plant_values(self, measures) -> tuple:
        f, low, high = measures
        return jnp.sqrt(f), low, jnp.sqrt(high)


def componentwise_gain(order, *, beta=None, fbar, g_low, gbar, eps, delta, nu, coefficients=None):
    """The K = [K_1..K_m] the componentwise theorem needs (the one home of its design):
    the least solution of (I - M) K >= b, K = (I - M)^-1 b, with

        M_ij = gbar_ij / g_low_j (i != j, M_ii = 0),
        b_i = ``required_gain(order, fbar=fbar_i, gbar=sum_j gbar_ij, eps, delta, nu)``,

    NaN where rho(M) >= 1 (``spectral_radius``: no K >= 0 solves it then).

    Theorem (componentwise, order r, m inputs). Let, along the trajectory, |F_i| <= fbar_i,
    G_ii >= g_low_i > 0, |G_ij| <= gbar_ij (gbar_ii bounds G_ii), |d_j| <= eps,
    |x_{d,i}^(k)| <= delta_k, |y_i^(k)| <= nu_k, and u_i = -(alpha |s_i| + K_i) / g_low_i
    sign(s_i). Then V = ||s||^2 / 2 satisfies V' <= -2 alpha (1 - mu) V with
    mu = lambda_max((M + M^T) / 2) wherever (I - M) K >= b. Proof: with a_i = |s_i|,
    s_i s_i' <= a_i b_i + G_ii s_i u_i + a_i sum_{j != i} |G_ij| |u_j|
    <= a_i b_i - (alpha a_i^2 + K_i a_i) + a_i sum_{j != i} M_ij (alpha a_j + K_j),
    since G_ii / g_low_i >= 1 and |G_ij| / g_low_j <= M_ij. Summed over i,
    V' <= a^T (b + M K - K) - alpha a^T (I - M) a <= -alpha (1 - mu) ||a||^2. A K >= 0
    with (I - M) K >= b > 0 exists iff rho(M) < 1 (then (I - M)^-1 = sum_k M^k >= 0; else
    the Perron vector w >= 0 of M^T gives 0 >= (1 - rho) w^T K >= w^T b > 0).
    """
    gbar = jnp.asarray(gbar)
    g_low = jnp.asarray(g_low)
    m = g_low.shape[-1]
    b = jnp.stack(
        [
            required_gain(
                order, beta=beta, fbar=jnp.asarray(fbar)[..., i], gbar=jnp.sum(gbar[..., i, :], -1),
                eps=eps, delta=delta, nu=nu, coefficients=coefficients,
            )
            for i in range(m)
        ],
        axis=-1,
    )  # fmt: skip
    M = coupling(gbar, g_low)
    K = jnp.linalg.solve(jnp.eye(m) - M, b[..., None])[..., 0]
    return jnp.where(spectral_radius(M)[..., None] < 1.0, K, jnp.nan)


def _xp(*arrays):
    """NumPy for NumPy inputs (a spec's check starts no JAX backend), else jax.numpy."""
    return np if all(isinstance(a, np.ndarray | float | int) for a in arrays) else jnp


def coupling(gbar, g_low):
    """M_ij = gbar_ij / g_low_j off the diagonal, 0 on it (``componentwise_gain``)."""
    xp = _xp(gbar, g_low)
    gbar, g_low = xp.asarray(gbar), xp.asarray(g_low)
    m = g_low.shape[-1]
    return xp.where(xp.eye(m, dtype=bool), 0.0, gbar / g_low[..., None, :])


def spectral_radius(M):
    """rho(M), the largest |eigenvalue| (closed form for m = 2: sqrt(M12 M21))."""
    xp = _xp(M)
    M = xp.asarray(M)
    if M.shape[-1] == 2:
        return xp.sqrt(xp.abs(M[..., 0, 1] * M[..., 1, 0]))
    return xp.max(xp.abs(xp.linalg.eigvals(M)), axis=-1)


@pytree_dataclass
class ComponentwiseController(_Multi, BoundController):
    """The componentwise law, u_i = -(alpha |s_i| + K_i) / g_low_i * sigma(s_i), for a
    diagonally dominant G (``componentwise_gain`` states and proves its theorem).

    ``fbar`` and ``g_low`` are ``[m]`` (or one number for all), ``gbar`` ``[m, m]``
    (gbar_ii bounds G_ii, gbar_ij |G_ij|; or one number), ``gain`` ``[m]`` when lumped;
    eps, delta_k and nu_k bound every component alike.
    """

    inputs: int = static(2)

    law: ClassVar[str] = "componentwise"
    RANGES: ClassVar[dict[str, Range]] = {
        **BoundController.RANGES,
        "fbar": STATED_NON_NEGATIVE,
        "gbar": STATED_POSITIVE,
    }

    def _vector(self, value):
        return jnp.broadcast_to(jnp.asarray(value), (self.inputs,))

    def _matrix(self):
        return jnp.broadcast_to(jnp.asarray(self.gbar), (self.inputs, self.inputs))

    def stated_gain(self):
        b = self.bounds()
        n = max(self.order, 2)
        return componentwise_gain(
            self.order,
            beta=self.beta,
            fbar=self._vector(self.fbar),
            g_low=self._vector(self.g_low),
            gbar=self._matrix(),
            eps=b["eps"],
            delta=tuple(b[f"delta{k}"] for k in range(1, n + 1)),
            nu=(b["nu"], *(b[f"nu{k}"] for k in range(2, n))),
            coefficients=self._coefficients() if self.coefficients is not None else None,
        )

    def gain_covers(self):
        """1.0 where every K_i >= the K_i its bounds require, 0.0 where not, NaN where a
        bound is not stated or the design is infeasible (rho(M) >= 1)."""
        need = self.stated_gain()
        ok = jnp.all(self._vector(self.lumped_gain()) >= need * (1.0 - 1e-6))
        return jnp.where(jnp.any(jnp.isnan(need)), jnp.nan, jnp.where(ok, 1.0, 0.0))

    def check_relations(self, where: str) -> None:
        """gbar_ii >= g_low_i; rho(M) < 1 where K is designed; the surface and the gain as
        for the SISO law."""
        m = self.inputs
        g_low, gbar = np.asarray(self.g_low, float), np.asarray(self.gbar, float)
        g_low = g_low if g_low.shape[-1:] == (m,) else g_low[..., None] * np.ones(m)
        gbar = gbar if gbar.shape[-2:] == (m, m) else gbar[..., None, None] * np.ones((m, m))
        diag = np.diagonal(gbar, axis1=-2, axis2=-1)
        bad = ~np.isnan(diag) & (diag < g_low)
        if np.any(bad):
            raise ValueError(
                f"{where}.gbar has a diagonal entry {float(diag[bad][0])!r} below g_low; "
                "accepted: gbar_ii >= g_low_i (g_low_i <= G_ii <= gbar_ii)"
            )
        if self.gain is None and not np.any(np.isnan(gbar)):
            rho = float(np.max(spectral_radius(coupling(gbar, g_low))))
            if rho >= 1.0:
                raise ValueError(
                    f"{where}: the componentwise design is infeasible: rho(M) = {rho:.4g} >= 1 "
                    "(M_ij = gbar_ij / g_low_j: G is not diagonally dominant enough, and no "
                    "K >= 0 solves (I - M) K >= b); accepted: rho(M) < 1, a lumped gain, or "
                    "law = 'unit_vector'"
                )
        self.check_surface_and_gain(where)

    def control(self, state, y, ref, t):
        s = self._surfaces(y, ref)
        K, g_low = self._vector(self.lumped_gain()), self._vector(self.g_low)
        return jnp.stack(
            [
                -(self.alpha * jnp.abs(si) + K[i]) * (1.0 / g_low[i]) * self.switching(si)
                for i, si in enumerate(s)
            ]
        )

    def measure(self, values):
        """The norm its bounds are stated in: the largest component."""
        return norm_inf(values)

    def norm_of(self, measure):
        return measure

    def plant_measures(self, F, G) -> tuple:
        """(max_i |F_i|, min_i G_ii, max_ij |G_ij|), then the same as ratios to their bounds
        (max_i |F_i| / fbar_i, min_i G_ii / g_low_i, max_ij |G_ij| / gbar_ij), which hold
        where <= 1 (>= 1 for g_low)."""
        m = self.inputs
        fbar, g_low, gbar = self._vector(self.fbar), self._vector(self.g_low), self._matrix()
        entries = [(i, j) for i in range(m) for j in range(m)]
        raw = (
            norm_inf(tuple(F[i] for i in range(m))),
            _least(tuple(G[i][i] for i in range(m))),
            norm_inf(tuple(G[i][j] for i, j in entries)),
        )
        ratios = (
            norm_inf(tuple(F[i] / fbar[i] for i in range(m))),
            _least(tuple(G[i][i] / g_low[i] for i in range(m))),
            norm_inf(tuple(G[i][j] / gbar[i, j] for i, j in entries)),
        )
        return raw + ratios

    def plant_values(self, measures) -> tuple:
        return measures


def _least(values):
    out = values[0]
    for v in values[1:]:
        out = jnp.minimum(out, v)
    return out
