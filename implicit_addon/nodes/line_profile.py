"""The interface of a kernel's convolution integrals: :class:`LineProfile`.

:mod:`.convolution` integrates a kernel along segments and over triangles
through four line integrals that each kernel's profile supplies (closed
forms in :mod:`.convolution` and :mod:`.profiles`); this base class holds
the interface and the normalization constants derived from it.
"""

import math

import numpy as np


class LineProfile:
    """Integrals of one kernel along lines and over planes (unnormalized).

    ``f(d2) = k(sqrt(d2) / R)`` as a function of the squared distance.
    Subclasses implement the moments; this class holds the constants.
    """

    name = ""
    support = 1.0
    edge_value = 0.0  # k(support): 0 for compact kernels

    @property
    def key(self):
        """What identifies the normalized profile (the name; kernels with parameters add them)."""
        return self.name

    # -- along a line: tau is the coordinate from the foot point ------------
    def line_moments(self, rho2, ta, tb, R, derivative=True):
        """``M_k = int tau^k f`` (k = 0, 1) and ``N_k = int tau^k f'`` (k = 0..2; ``None``
        without ``derivative``)."""
        raise NotImplementedError

    # -- over a plane, fan decomposition ------------------------------------
    def fan_line(self, d, z, s1, s2, R, derivative=True):
        """``d * int_{s1}^{s2} Psi(d^2 + s^2) ds`` for ``f`` and (if asked) for ``f'``."""
        raise NotImplementedError

    def radial(self, rc, z, R):
        """``Phi(rc) = int_0^rc f(r^2 + z^2) r dr`` for ``f`` and ``f'``."""
        raise NotImplementedError

    def edge_phi(self, d, z, s1, s2, R, derivative=True):
        """``int_{s1}^{s2} Phi(sqrt(d^2 + s^2)) ds`` for ``f`` and (if asked) ``f'``."""
        raise NotImplementedError

    # -- normalization -------------------------------------------------------
    @property
    def line_norm(self):
        """``C_1``: integral of ``k`` along a full line through the center (R = 1)."""
        m = self.line_moments(np.zeros(1), np.array([-self.support]), np.array([self.support]), 1.0)
        return float(m[0][0])

    @property
    def plane_norm(self):
        """``C_2``: integral of ``k`` over a full plane through the center (R = 1)."""
        return float(2.0 * math.pi * self.radial(np.array([self.support]), np.zeros(1), 1.0)[0][0])
