"""The copper-only thermal step as native code (this module is compiled by mypyc).

``x' = A_d x + B_q q + b_c T_c`` with ``q_h = I_rms^2 (a_h + b_h x_h)`` for the heated nodes —
the arithmetic of the generated kernel in :mod:`controller.thermal.model`, term by term and in the
same order (every A_d term, then the heated nodes' loss terms, then the coolant), so both give the
same floats. Interpreted, the generated straight-line function is the faster form; compiled, this
loop is, so :mod:`controller.thermal.model` picks by :data:`RUNS_COMPILED`.
"""

from __future__ import annotations

#: True when this module runs compiled (mypyc).
RUNS_COMPILED = not __file__.endswith(".py")


class CopperKernel:
    """One copper-only network's step; coefficients as plain float lists (°C, W, A^2)."""

    def __init__(self, ad: list[list[float]], bq: list[list[float]], bc: list[float],
                 heated: list[int], loss_a: list[float], loss_b: list[float]) -> None:
        """``ad[i][j]``: state transition; ``bq[i][k]``: input of the k-th heated node's loss
        [K/W]; ``bc[i]``: coolant input; ``heated``: heated node indices; ``loss_a``/``loss_b``:
        their copper coefficients, Q = I^2 (a + b T) [W/A^2, W/(A^2 K)]."""
        self.ad = ad
        self.bq = bq
        self.bc = bc
        self.heated = heated
        self.loss_a = loss_a
        self.loss_b = loss_b
        self.n = len(ad)
        self._q = [0.0] * len(heated)
        self._out = [0.0] * len(ad)

    def step(self, x: tuple[float, ...], i2: float, tc: float) -> tuple[float, ...]:
        """The next node temperatures [°C] after one step at I_rms^2 ``i2`` [A^2] and coolant
        ``tc`` [°C]."""
        q = self._q
        heated = self.heated
        for k in range(len(heated)):
            q[k] = i2 * (self.loss_a[k] + self.loss_b[k] * x[heated[k]])
        out = self._out
        n = self.n
        for i in range(n):
            row = self.ad[i]
            acc = row[0] * x[0]
            for j in range(1, n):
                acc = acc + row[j] * x[j]
            bq = self.bq[i]
            for k in range(len(heated)):
                acc = acc + bq[k] * q[k]
            out[i] = acc + self.bc[i] * tc
        return tuple(out)


class CopperPair:
    """Two networks stepped in one call (e.g. the RL and RR motors)."""

    def __init__(self, a: CopperKernel, b: CopperKernel) -> None:
        self.a = a
        self.b = b

    def step(self, xa: tuple[float, ...], ia2: float, tca: float,
             xb: tuple[float, ...], ib2: float, tcb: float
             ) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Both next states (see :meth:`CopperKernel.step`)."""
        return self.a.step(xa, ia2, tca), self.b.step(xb, ib2, tcb)
