"""A library of plants beyond the paper's, in companion form, for one trajectory.

SISO, order n:  x = [y, y', ..., y^(n-1)],   y^(n) = f(x, t) + g(x, t) (u + d(t)).
MIMO, m inputs, order n per output, state stacked by derivative, x[k m + i] = y_i^(k):
                y^(n) = F(x, t) + G(x, t) (u + d(t)),  F: [m], G: [m, m].

Every plant states where its equations and its default parameters come from, the map from
its physical coordinates to companion form, and where that map is valid. ``order``,
``inputs``, ``STATES``, ``UNITS``, ``INPUT_UNITS``, ``RANGES`` and ``PARAM_UNITS`` describe
it; ``f``, ``g`` (and ``fg``, sharing work between them) are all the engine reads.
"""

from __future__ import annotations

from typing import Any, ClassVar

import jax.numpy as jnp
import numpy as np

from boundjax.engine import fastmath
from boundjax.engine.pytree import pytree_dataclass
from boundjax.engine.ranges import ANY, NON_NEGATIVE, POSITIVE, Range


@pytree_dataclass
class DCMotor:
    """Armature-controlled DC motor, position output, with armature inductance; order 3.

    Physical model (University of Michigan, Control Tutorials for MATLAB and Simulink,
    "Introduction: DC Motor Position: System Modeling"; the default constants are the
    same site's "DC Motor Speed: System Modeling" motor), state (theta, omega, i):

        J omega' + b omega = K i,        L i' + R i = V - K omega,       theta' = omega.

    Companion form, y = theta: y'' = omega' = (K i - b omega) / J, and with
    i = (J y'' + b y') / K,

        y''' = -(K^2 + R b) / (J L) y' - (R / L + b / J) y'' + K / (J L) V,

    so f = -(K^2 + R b)/(J L) y' - (R/L + b/J) y'' and g = K / (J L) (2 rad/(V s^3) with
    the defaults). The map (theta, omega, i) -> (theta, omega, (K i - b omega)/J) is linear
    and invertible for K != 0: valid everywhere. The input (and d) is the voltage V.

    J: rotor inertia (kg m^2), b: viscous friction (N m s), K: torque and back-emf
    constant (N m/A = V s/rad), R: resistance (ohm), L: inductance (H).
    """

    J: Any = 0.01
    b: Any = 0.1
    K: Any = 0.01
    R: Any = 1.0
    L: Any = 0.5

    order: ClassVar[int] = 3
    inputs: ClassVar[int] = 1
    STATES: ClassVar[tuple] = ("theta", "omega", "omega'")
    UNITS: ClassVar[tuple] = ("rad", "rad/s", "rad/s^2")
    INPUT_UNITS: ClassVar[tuple] = ("V",)
    PARAM_UNITS: ClassVar[dict] = {"J": "kg m^2", "b": "N m s", "K": "N m/A", "R": "ohm", "L": "H"}
    RANGES: ClassVar[dict[str, Range]] = {
        "J": POSITIVE,
        "b": NON_NEGATIVE,
        "K": POSITIVE,
        "R": NON_NEGATIVE,
        "L": POSITIVE,
    }

    def f(self, x, t):
        JL = self.J * self.L
        return (
            -(self.K**2 + self.R * self.b) / JL * x[1] - (self.R / self.L + self.b / self.J) * x[2]
        )

    def g(self, x, t):
        # zeros_like, not 0.0 * x[0]: a g free of the state is computed once per sample,
        # not at every RK4 stage (376 operations per row and sample against 393)
        return self.K / (self.J * self.L) + jnp.zeros_like(x[0])


@pytree_dataclass
class MagneticLevitation:
    """Magnetic levitation of a steel ball under an electromagnet; order 3, input voltage.

    Physical model (H. K. Khalil, Nonlinear Systems, 3rd ed., Exercise 1.18; constants of
    Example 12.8), y the ball's distance below the magnet (m, positive down), i the coil
    current (A), v the voltage (V):

        m y'' = -k y' + m g0 + F(y, i),          F = -L0 a i^2 / (2 (a + y)^2),
        d(L(y) i)/dt + R i = v,                  L(y) = L1 + L0 a / (a + y),

    so L(y) i' = v - R i + L0 a y' i / (a + y)^2.

    Companion form, x = [y, y', y''], derived by differentiating y'' once more. Write
    r = a + y, w = g0 - (k/m) y' - y'' (the magnet's pull per unit mass, L0 a i^2/(2 m r^2)),
    so that i = r sqrt(2 m w / (L0 a)) on the branch i > 0. Then

        y''' = -(k/m) y'' + 2 w [ y'/r + (R - L0 a y' / r^2) / L(y) ]
               - 2 sqrt(L0 a w / (2 m)) / (r L(y)) v,

    i.e. f = -(k/m) y'' + 2 w (y'/r + (R - L0 a y'/r^2)/L(y)) and
    g = -2 sqrt(L0 a w / (2 m)) / (r L(y)) (= -L0 a i / (m r^2 L(y))).

    Valid where the current is positive (w > 0: the magnet pulls; i is sqrt(w), so the
    sign of i is lost and i < 0 is not represented) and the ball is below the magnet face
    (y >= 0, so r > 0 and L(y) > 0). Outside (w < 0), f is finite but g is NaN, which the
    simulator counts as divergence. g < 0 there: more voltage, more pull, less y'''
    (y points down), so a bounds law written for g >= g_low > 0 drives -v (or -y).
    """

    m: Any = 0.1
    k: Any = 0.001
    a: Any = 0.05
    L0: Any = 0.01
    L1: Any = 0.02
    R: Any = 1.0
    g0: Any = 9.81

    order: ClassVar[int] = 3
    inputs: ClassVar[int] = 1
    STATES: ClassVar[tuple] = ("y", "y'", "y''")
    UNITS: ClassVar[tuple] = ("m", "m/s", "m/s^2")
    INPUT_UNITS: ClassVar[tuple] = ("V",)
    PARAM_UNITS: ClassVar[dict] = {
        "m": "kg", "k": "N s/m", "a": "m", "L0": "H", "L1": "H", "R": "ohm", "g0": "m/s^2",
    }  # fmt: skip
    RANGES: ClassVar[dict[str, Range]] = {
        "m": POSITIVE,
        "k": NON_NEGATIVE,
        "a": POSITIVE,
        "L0": POSITIVE,
        "L1": NON_NEGATIVE,
        "R": NON_NEGATIVE,
        "g0": ANY,
    }

    def fg(self, x, t):
        """(f, g) sharing r, L(y) and w; g is NaN where w < 0 (no positive current)."""
        y, v, acc = x[0], x[1], x[2]
        r = self.a + y
        L0a = self.L0 * self.a
        Ly = self.L1 + L0a / r
        w = self.g0 - (self.k / self.m) * v - acc
        f = -(self.k / self.m) * acc + 2.0 * w * (v / r + (self.R - L0a * v / (r * r)) / Ly)
        g = -2.0 * jnp.sqrt(L0a * w / (2.0 * self.m)) / (r * Ly)
        return f, g

    def f(self, x, t):
        return self.fg(x, t)[0]

    def g(self, x, t):
        return self.fg(x, t)[1]


@pytree_dataclass
class FlexibleJointArm:
    """Single-link arm with a flexible joint (Spong's model); order 4, input torque.

    Physical model (M. W. Spong, "Modeling and control of elastic joint robots", ASME J.
    Dyn. Syst. Meas. Control 109 (1987) 310-319; the single-link example of the
    feedback-linearization chapter of Spong, Hutchinson and Vidyasagar, Robot Modeling and
    Control, Wiley 2006), q1 the link angle from the downward vertical, q2 the motor
    (rotor) angle, u the motor torque:

        I q1'' + MgL sin q1 + k (q1 - q2) = 0,          J q2'' - k (q1 - q2) = u.

    Companion form, y = q1: y'' = -(MgL sin y + k (y - q2)) / I,
    y''' = -(MgL cos y y' + k (y' - q2')) / I, and with k (y - q2) = -(I y'' + MgL sin y),

        y'''' = (MgL/I) sin y y'^2 - (MgL cos y + k)/I y'' - k/(I J) (I y'' + MgL sin y)
                + k/(I J) u,

    so g = k / (I J), constant. The map (q1, q2, q1', q2') -> (y, y', y'', y''') is a
    global diffeomorphism for k > 0 (q2 = y + (I y'' + MgL sin y)/k,
    q2' = y' + (I y''' + MgL cos y y')/k): valid everywhere.

    I: link inertia (kg m^2), J: rotor inertia (kg m^2), MgL: the link's mass times gravity
    times the distance of its centre of mass from the joint (N m), k: joint stiffness
    (N m/rad). The defaults (I = J = 1, MgL = 10, k = 100) are illustrative, not a measured
    arm: a joint mode sqrt(k (1/I + 1/J)) = 14 rad/s above the pendulum's sqrt(MgL/I) =
    3.2 rad/s.
    """

    I: Any = 1.0  # noqa: E741  (Spong's symbol)
    J: Any = 1.0
    MgL: Any = 10.0
    k: Any = 100.0

    order: ClassVar[int] = 4
    inputs: ClassVar[int] = 1
    STATES: ClassVar[tuple] = ("q1", "q1'", "q1''", "q1'''")
    UNITS: ClassVar[tuple] = ("rad", "rad/s", "rad/s^2", "rad/s^3")
    INPUT_UNITS: ClassVar[tuple] = ("N m",)
    PARAM_UNITS: ClassVar[dict] = {"I": "kg m^2", "J": "kg m^2", "MgL": "N m", "k": "N m/rad"}
    RANGES: ClassVar[dict[str, Range]] = {
        "I": POSITIVE,
        "J": POSITIVE,
        "MgL": ANY,
        "k": POSITIVE,
    }

    def f(self, x, t):
        s, c = fastmath.state_sincos(x[0])
        a = self.MgL / self.I
        return (
            a * s * x[1] ** 2
            - (a * c + self.k / self.I) * x[2]
            - self.k / (self.I * self.J) * (self.I * x[2] + self.MgL * s)
        )

    def g(self, x, t):
        return self.k / (self.I * self.J) + jnp.zeros_like(x[0])


@pytree_dataclass
class Duffing:
    """Forced Duffing oscillator with the input on the acceleration; order 2.

        y'' + delta y' + alpha y + beta y^3 = gamma cos(omega t) + b (u + d)

    (G. Duffing, 1918; the form and the defaults alpha = -1, beta = 1, delta = 0.25,
    gamma = 0.3, omega = 1, a double-well oscillator with a strange attractor, are those of
    J. Guckenheimer and P. Holmes, Nonlinear Oscillations, Dynamical Systems, and
    Bifurcations of Vector Fields, Springer 1983, Section 2.2; I. Kovacic and M. J.
    Brennan, The Duffing Equation, Wiley 2011, for the general coefficients).
    Already in companion form, x = [y, y']: f = -delta y' - alpha y - beta y^3 +
    gamma cos(omega t) (time-varying), g = b. Valid everywhere.
    """

    delta: Any = 0.25
    alpha: Any = -1.0
    beta: Any = 1.0
    gamma: Any = 0.3
    omega: Any = 1.0
    b: Any = 1.0

    order: ClassVar[int] = 2
    inputs: ClassVar[int] = 1
    STATES: ClassVar[tuple] = ("y", "y'")
    UNITS: ClassVar[tuple] = ("", "1/s")
    INPUT_UNITS: ClassVar[tuple] = ("1/s^2",)
    PARAM_UNITS: ClassVar[dict] = {
        "delta": "1/s", "alpha": "1/s^2", "beta": "1/s^2", "gamma": "1/s^2", "omega": "rad/s",
        "b": "",
    }  # fmt: skip
    RANGES: ClassVar[dict[str, Range]] = {
        "delta": ANY,
        "alpha": ANY,
        "beta": ANY,
        "gamma": ANY,
        "omega": ANY,
        "b": POSITIVE,
    }

    def f(self, x, t):
        y = x[0]
        forcing = self.gamma * fastmath.cos(self.omega * t)
        return -self.delta * x[1] - self.alpha * y - self.beta * y**3 + forcing

    def g(self, x, t):
        return self.b + jnp.zeros_like(x[0])


@pytree_dataclass
class VanDerPol:
    """Van der Pol oscillator with the input on the acceleration; order 2.

        y'' - mu (1 - y^2) y' + y = b (u + d)

    (B. van der Pol, 1926; Khalil, Nonlinear Systems, 3rd ed., Section 1.2.4, the
    negative-resistance oscillator, with epsilon = mu; mu = 1). Already in companion
    form, x = [y, y']: f = mu (1 - y^2) y' - y, g = b. Valid everywhere.
    """

    mu: Any = 1.0
    b: Any = 1.0

    order: ClassVar[int] = 2
    inputs: ClassVar[int] = 1
    STATES: ClassVar[tuple] = ("y", "y'")
    UNITS: ClassVar[tuple] = ("", "1/s")
    INPUT_UNITS: ClassVar[tuple] = ("1/s^2",)
    PARAM_UNITS: ClassVar[dict] = {"mu": "1/s", "b": ""}
    RANGES: ClassVar[dict[str, Range]] = {"mu": ANY, "b": POSITIVE}

    def f(self, x, t):
        y = x[0]
        return self.mu * (1.0 - y * y) * x[1] - y

    def g(self, x, t):
        return self.b + jnp.zeros_like(x[0])


@pytree_dataclass
class TwoLinkArm:
    """Two-link planar revolute arm in a vertical plane; order 2, inputs 2 (joint torques).

        M(q) q'' + C(q, q') q' + grav(q) = u + d                 (Lagrange's equations)

    with q1 the first link's angle from the horizontal and q2 the elbow's relative angle,
    gravity along -y, rigid links of mass m_i, length l_i, centre of mass at lc_i from
    the joint, inertia I_i about the centre of mass (M. W. Spong, S. Hutchinson and
    M. Vidyasagar, Robot Modeling and Control, Wiley 2006, Section 7.4, the planar elbow
    manipulator):

        M11 = m1 lc1^2 + m2 (l1^2 + lc2^2 + 2 l1 lc2 cos q2) + I1 + I2
        M12 = M21 = m2 (lc2^2 + l1 lc2 cos q2) + I2,          M22 = m2 lc2^2 + I2
        h = -m2 l1 lc2 sin q2,   C = [[h q2', h (q1' + q2')], [-h q1', 0]]   (Christoffel)
        grav = [(m1 lc1 + m2 l1) a cos q1 + m2 lc2 a cos(q1 + q2), m2 lc2 a cos(q1 + q2)]

    Companion form, x = [q1, q2, q1', q2'] (stacked by derivative): G = M^-1 and
    F = -M^-1 (C q' + grav); M is symmetric positive definite where
    det M = (m1 lc1^2 + m2 l1^2 + I1)(m2 lc2^2 + I2) - (m2 l1 lc2 cos q2)^2 > 0, and its
    least value, (m1 lc1^2 + I1)(m2 lc2^2 + I2) + m2 l1^2 I2 at cos q2 = +-1, is positive
    for every physical arm (``check_relations`` refuses one where it is not), so the form
    is valid everywhere. l2 enters the kinematics only (the tip), not the dynamics.

    Defaults: the Acrobot benchmark's links (R. S. Sutton and A. G. Barto, Reinforcement
    Learning: An Introduction, MIT Press 1998, Section 11.3; Gymnasium's
    classic_control/acrobot.py): m1 = m2 = 1 kg, l1 = l2 = 1 m, lc1 = lc2 = 0.5 m,
    I1 = I2 = 1 kg m^2, a = 9.8 m/s^2; here both joints are actuated.
    """

    m1: Any = 1.0
    m2: Any = 1.0
    l1: Any = 1.0
    l2: Any = 1.0
    lc1: Any = 0.5
    lc2: Any = 0.5
    I1: Any = 1.0
    I2: Any = 1.0
    a: Any = 9.8

    order: ClassVar[int] = 2
    inputs: ClassVar[int] = 2
    STATES: ClassVar[tuple] = ("q1", "q2", "q1'", "q2'")
    UNITS: ClassVar[tuple] = ("rad", "rad", "rad/s", "rad/s")
    INPUT_UNITS: ClassVar[tuple] = ("N m", "N m")
    PARAM_UNITS: ClassVar[dict] = {
        "m1": "kg", "m2": "kg", "l1": "m", "l2": "m", "lc1": "m", "lc2": "m",
        "I1": "kg m^2", "I2": "kg m^2", "a": "m/s^2",
    }  # fmt: skip
    RANGES: ClassVar[dict[str, Range]] = {
        "m1": POSITIVE,
        "m2": POSITIVE,
        "l1": POSITIVE,
        "l2": POSITIVE,
        "lc1": NON_NEGATIVE,
        "lc2": NON_NEGATIVE,
        "I1": NON_NEGATIVE,
        "I2": NON_NEGATIVE,
        "a": ANY,
    }

    def check_relations(self, where: str) -> None:
        """M(q) invertible for every q: the least det M, at cos q2 = +-1, is positive."""
        v = {k: np.asarray(getattr(self, k), float) for k in ("m1", "m2", "l1", "lc1", "lc2")}
        I1, I2 = np.asarray(self.I1, float), np.asarray(self.I2, float)
        least = (v["m1"] * v["lc1"] ** 2 + I1) * (v["m2"] * v["lc2"] ** 2 + I2)
        least = least + v["m2"] * v["l1"] ** 2 * I2
        if np.any(least <= 0):
            raise ValueError(
                f"{where}: (m1 lc1^2 + I1)(m2 lc2^2 + I2) + m2 l1^2 I2 = "
                f"{float(np.min(least))!r} is invalid (M(q) singular at cos q2 = +-1); "
                "accepted: > 0, e.g. I2 > 0"
            )

    def _terms(self, x):
        s1, c1 = fastmath.state_sincos(x[0])
        s2, c2 = fastmath.state_sincos(x[1])
        return s1, c1, s2, c2, c1 * c2 - s1 * s2  # cos(q1 + q2)

    def mass(self, x):
        """M(q) as (M11, M12, M22); ``x`` the state (q read from x[0], x[1])."""
        return self._mass(self._terms(x)[3])

    def _mass(self, c2):
        m2l1lc2 = self.m2 * self.l1 * self.lc2
        m22 = self.m2 * self.lc2**2 + self.I2
        m12 = m22 + m2l1lc2 * c2
        m11 = self.m1 * self.lc1**2 + self.m2 * self.l1**2 + self.I1 + m22 + 2.0 * m2l1lc2 * c2
        return m11, m12, m22

    def coriolis(self, x):
        """C(q, q') as [[C11, C12], [C21, C22]] (the Christoffel form: M' - 2C is skew)."""
        h = -self.m2 * self.l1 * self.lc2 * self._terms(x)[2]
        qd1, qd2 = x[2], x[3]
        return jnp.stack([jnp.stack([h * qd2, h * (qd1 + qd2)]), jnp.stack([-h * qd1, 0.0 * h])])

    def gravity(self, x):
        """grav(q), [2]."""
        _, c1, _, _, c12 = self._terms(x)
        g2 = self.m2 * self.lc2 * self.a * c12
        return jnp.stack([(self.m1 * self.lc1 + self.m2 * self.l1) * self.a * c1 + g2, g2])

    def fg(self, x, t):
        """(F [2], G [2, 2]) from one M, its closed-form inverse and one C q' + grav."""
        s1, c1, s2, c2, c12 = self._terms(x)
        m11, m12, m22 = self._mass(c2)
        inv_det = 1.0 / (m11 * m22 - m12 * m12)
        G11, G12, G22 = m22 * inv_det, -m12 * inv_det, m11 * inv_det
        qd1, qd2 = x[2], x[3]
        h = -self.m2 * self.l1 * self.lc2 * s2
        g2 = self.m2 * self.lc2 * self.a * c12
        b1 = (
            h * qd2 * (2.0 * qd1 + qd2)
            + (self.m1 * self.lc1 + self.m2 * self.l1) * self.a * c1
            + g2
        )
        b2 = -h * qd1 * qd1 + g2
        F = jnp.stack([-(G11 * b1 + G12 * b2), -(G12 * b1 + G22 * b2)])
        G = jnp.stack([jnp.stack([G11, G12]), jnp.stack([G12, G22])])
        return F, G

    def f(self, x, t):
        return self.fg(x, t)[0]

    def g(self, x, t):
        return self.fg(x, t)[1]


PLANTS = (DCMotor, MagneticLevitation, FlexibleJointArm, Duffing, VanDerPol, TwoLinkArm)
