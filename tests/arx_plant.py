"""A known ARX(2, 2) plant and the black-box model identified on it (cosim.tools.identification.identify_arx),
for the identification tests and the native law's parity on a non-physical model."""
from __future__ import annotations

import numpy as np

from cosim.tools import linearize as lin

A1 = np.array([[0.4, 0.002], [-1.0, 0.2]])
A2 = np.array([[0.1, 0.0], [0.5, -0.1]])
B1 = np.array([[-0.3, 0.1], [2.0, 25.0]])
B2 = np.array([[0.05, -0.02], [1.0, 3.0]])
Y0, U0 = np.array([12.0, 800.0]), np.array([25.0, 30.0])


def simulate(u, noise=0.0, seed=0):
    """A known ARX(2, 2) plant in the module's indexing: row k of u produces y[k]."""
    rng = np.random.default_rng(seed)
    du = u - U0
    dy = np.zeros((len(u), 2))
    for k in range(len(u)):
        prev = dy[k - 1] if k >= 1 else 0 * Y0
        prev2 = dy[k - 2] if k >= 2 else 0 * Y0
        uprev = du[k - 1] if k >= 1 else 0 * U0
        dy[k] = A1 @ prev + A2 @ prev2 + B1 @ du[k] + B2 @ uprev + noise * rng.standard_normal(2)
    return Y0 + dy


def identify(noise=0.0):
    """The ARX model ``identify_arx`` gives for 1,500 cycles of excitation of :func:`simulate` (its dict)."""
    u = lin.excitation(1500, U0, np.array([6.0, 2.0]), seed=3)
    return lin.identify_arx(Y0, simulate(u, noise), U0, u, 1 / 3, {"cycles": 1500})
