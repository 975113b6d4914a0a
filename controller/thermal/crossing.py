"""The scalar part of the thermal predictor's table query (compiled by mypyc).

:class:`controller.thermal.horizon.HorizonTable` answers "the largest constant copper-heating
``s = I^2`` that keeps every node ≤ T_max over the horizon" by a bracket on its grid of K(s)
(numpy matrix-vector products: the fast way for tables of this size, also compiled — a plain-loop
version over float lists measured 2-3× slower than numpy here) and a root find on the cubic
interpolant of the binding row. The root find is scalar float arithmetic, called ~10 times a
query: it lives here, compiled with the hot path (same floats as interpreted: IEEE doubles, the
same operations in the same order).
"""

from __future__ import annotations

from collections.abc import Sequence

from controller.thermal.roots import largest_below


def lagrange_weights(nodes: Sequence[float], s: float) -> tuple[float, float, float, float]:
    """Cubic Lagrange weights of the 4 ``nodes`` at ``s``."""
    s0, s1, s2, s3 = nodes[0], nodes[1], nodes[2], nodes[3]
    d0, d1, d2, d3 = s - s0, s - s1, s - s2, s - s3
    return (
        d1 * d2 * d3 / ((s0 - s1) * (s0 - s2) * (s0 - s3)),
        d0 * d2 * d3 / ((s1 - s0) * (s1 - s2) * (s1 - s3)),
        d0 * d1 * d3 / ((s2 - s0) * (s2 - s1) * (s2 - s3)),
        d0 * d1 * d2 / ((s3 - s0) * (s3 - s1) * (s3 - s2)),
    )


def scalar_crossing(
    nodes: Sequence[float], values: Sequence[float], lo: float, hi: float, level: float
) -> float:
    """Largest s in [lo, hi] below the crossing of the cubic through (nodes, values) with ``level``
    (Illinois iterations; the cubic is <= level at lo and > level at hi)."""
    v0, v1, v2, v3 = values[0], values[1], values[2], values[3]
    n0, n1, n2, n3 = nodes[0], nodes[1], nodes[2], nodes[3]

    def f(s: float) -> float:
        w0, w1, w2, w3 = lagrange_weights((n0, n1, n2, n3), s)
        return w0 * v0 + w1 * v1 + w2 * v2 + w3 * v3 - level

    f_lo, f_hi = f(lo), f(hi)
    if f_lo > 0.0:
        return lo
    return largest_below(f, lo, hi, f_lo, f_hi, tol=1e-5, rel_width=1e-13, max_iter=60)
