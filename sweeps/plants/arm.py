"""A two-link planar arm written as a user would, for `type = "python"` specs.

M(q) q'' + C(q, q') q' + grav(q) = u + d (the planar elbow manipulator of Spong,
Hutchinson and Vidyasagar, Robot Modeling and Control, Section 7.4), with the Acrobot
benchmark's links as defaults. Two inputs (the joint torques), relative degree 2 per
joint: the state is stacked by derivative, x = [q1, q2, q1', q2'], and
q'' = F + G (u + d) with G = M^-1 and F = -M^-1 (C q' + grav).
"""

import dataclasses

import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class TwoLinkArm:
    m1: float = 1.0  # link masses (kg); m2 carries the payload
    m2: float = 1.0
    l1: float = 1.0  # first link's length (m)
    lc1: float = 0.5  # joint to centre of mass (m)
    lc2: float = 0.5
    I1: float = 1.0  # inertias about the centres of mass (kg m^2)
    I2: float = 1.0
    a: float = 9.8  # gravity (m/s^2)

    order = 2
    inputs = 2
    STATES = ("q1", "q2", "q1'", "q2'")
    UNITS = ("rad", "rad", "rad/s", "rad/s")
    INPUT_UNITS = ("N m", "N m")
    PARAM_UNITS = {"m1": "kg", "m2": "kg", "l1": "m", "lc1": "m", "lc2": "m",
                   "I1": "kg m^2", "I2": "kg m^2", "a": "m/s^2"}  # fmt: skip

    def fg(self, x, t):
        q1, q2, w1, w2 = x[0], x[1], x[2], x[3]
        k = self.m2 * self.l1 * self.lc2
        m22 = self.m2 * self.lc2**2 + self.I2
        m12 = m22 + k * jnp.cos(q2)
        m11 = self.m1 * self.lc1**2 + self.m2 * self.l1**2 + self.I1 + m22 + 2 * k * jnp.cos(q2)
        h = -k * jnp.sin(q2)
        g2 = self.m2 * self.lc2 * self.a * jnp.cos(q1 + q2)
        g1 = (self.m1 * self.lc1 + self.m2 * self.l1) * self.a * jnp.cos(q1) + g2
        bias = jnp.stack([h * w2 * (2 * w1 + w2) + g1, -h * w1 * w1 + g2])  # C q' + grav
        G = jnp.stack([jnp.stack([m22, -m12]), jnp.stack([-m12, m11])]) / (m11 * m22 - m12**2)
        return -G @ bias, G

    def f(self, x, t):
        return self.fg(x, t)[0]

    def g(self, x, t):
        return self.fg(x, t)[1]
