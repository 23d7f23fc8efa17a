"""The scalar hard-core/soft-shell Hertz law, eq. (1) and (3).

With ``delta_c = R - Rc`` (the paper's switch) and ``A = E0 sqrt(Rh)``,
``B = Ec sqrt(Rh)`` (``Rh`` the contact radius: R for cell-cell, R_eq for
cell-gel):

* ``delta <= delta_c``: ``U = A delta^(5/2)``, ``F = 5/2 A delta^(3/2)``
* ``delta > delta_c``: ``U = A delta_c^(5/2) + 5/2 A delta_c^(3/2) (delta - delta_c)
  + B (delta - delta_c)^(5/2)``,
  ``F = 5/2 (A delta_c^(3/2) + B (delta - delta_c)^(3/2))``

so that ``F = dU/d delta`` exactly and both are continuous at the switch.
"""
import math

from .._numba import JIT, njit


@njit(**JIT)
def hertz_shell_core(delta, A, B, delta_c):
    """Energy (pN um) and repulsive force magnitude (pN) at overlap ``delta`` (um)."""
    if delta <= 0.0:
        return 0.0, 0.0
    if delta <= delta_c:
        sq = math.sqrt(delta)
        return A * delta * delta * sq, 2.5 * A * delta * sq
    sc = math.sqrt(delta_c)
    x = delta - delta_c
    sx = math.sqrt(x)
    u = A * delta_c * delta_c * sc + 2.5 * A * delta_c * sc * x + B * x * x * sx
    f = 2.5 * (A * delta_c * sc + B * x * sx)
    return u, f


@njit(**JIT)
def hertz_stiffness(delta, A, B, delta_c):
    """Contact stiffness ``dF/d delta`` (pN/um) of :func:`hertz_shell_core`."""
    if delta <= 0.0:
        return 0.0
    if delta <= delta_c:
        return 3.75 * A * math.sqrt(delta)
    return 3.75 * B * math.sqrt(delta - delta_c)
