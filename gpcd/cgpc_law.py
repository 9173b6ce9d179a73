"""The constrained GPC's law in the control step: the programme of :mod:`gpcd.cgpc` solved each
cycle by DAQP (a dense dual active-set solver made for embedded MPC; the ``cgpc`` extra).

Per cycle: the bounds move with x(k) (one matrix-vector product into preallocated buffers). When
the unconstrained plan (v = 0, the gpc command) already meets every bound, it is the optimum and
no solve is run. Otherwise DAQP's workspace, set up once, is updated with the bounds and
warm-started from the last cycle's working set, which DAQP keeps with its factorisation. (Shifting
that set by one step costs more than it saves: handed a working set, DAQP refactorises it; in a
development run from 16.7° at 1 N m, N = 100, the same iterations, a step p50 of 129 µs against
54 µs.) A cold
solve starts from the empty set. A solve that fails, hits ``max_iterations`` or, in real time, its
time limit applies the clamped unconstrained law that cycle and is counted in
:attr:`ConstrainedLaw.fallbacks`.

DAQP's Python binding allocates per solve: the solution and multiplier arrays and an info dict
(tests/bench/cgpc_solve.py measures it); nothing else here allocates per call.
"""

from __future__ import annotations

import numpy as np

from gpcd.cgpc import CondensedQp

CUT_SHORT = (-4, -7)
"""DAQP's exit flags of a solve stopped by its iteration limit and by its time limit."""


class ConstrainedLaw:
    """Δu(k) of the constrained criterion for x_e(k) = [θ1, θ̇1, θ̇2, u(k−1)]."""

    __slots__ = ("qp", "model", "k0", "k1", "k2", "k3", "scale0", "x", "off", "bu", "bl",
                 "sense", "violated", "zero", "warm", "fallbacks", "solves", "iterations", "z")

    def __init__(self, qp: CondensedQp, max_iterations: int, time_limit_s: float = 0.0) -> None:
        """``time_limit_s`` [s]: DAQP's own bound on a solve's time (0: none); a solve cut by it
        or by ``max_iterations`` is a fallback."""
        import daqp  # the cgpc extra: imported only when cgpc is configured

        self.qp = qp
        self.k0, self.k1, self.k2, self.k3 = (float(v) for v in qp.gains[0])
        self.scale0 = float(qp.scale[0])
        m = qp.matrix.shape[0]
        self.x = np.zeros(4)
        self.off = np.zeros(m)
        self.bu = qp.upper.copy()
        self.bl = qp.lower.copy()
        self.violated = np.zeros(m, dtype=bool)
        self.zero = np.zeros(())
        self.sense = np.zeros(m, dtype=np.int32)
        """All zero: the empty working set a cold solve starts from."""
        self.model = daqp.Model()
        flag, _ = self.model.setup(qp.hessian, qp.linear, qp.matrix, self.bu, self.bl,
                                   self.sense)
        if flag < 0:
            raise RuntimeError(f"DAQP refused the condensed programme (exit flag {flag})")
        self.model.settings = {"iter_limit": max_iterations, "time_limit": time_limit_s}
        self.warm = False
        self.fallbacks = 0
        """Cycles that applied the clamped unconstrained law: the solver failed or hit its cap."""
        self.solves = 0
        """Cycles that ran the solver (the others met every bound unconstrained)."""
        self.iterations = 0
        """The last solve's iterations."""
        self.z: np.ndarray | None = None
        """The last solve's solution (scaled variables), None after an unconstrained cycle."""

    def reset(self) -> None:
        """Forget the working set (a new run, or after a fault)."""
        self.warm = False
        self.z = None

    def delta_u(self, th1: float, w1: float, w2: float, u_prev: float) -> float:
        """Δu(k) [N m]: the first move of the constrained optimum (or of the unconstrained law
        when every bound holds without constraint, or on a fallback)."""
        unconstrained = -(self.k0 * th1 + self.k1 * w1 + self.k2 * w2 + self.k3 * u_prev)
        x = self.x
        x[0] = th1
        x[1] = w1
        x[2] = w2
        x[3] = u_prev
        qp = self.qp
        np.dot(qp.offset, x, out=self.off)
        np.subtract(qp.upper, self.off, out=self.bu)
        np.subtract(qp.lower, self.off, out=self.bl)
        # (reductions such as .min() allocate ~1 kB per call; a comparison into a buffer and a
        # count do not)
        viol, zero = self.violated, self.zero
        if not (np.count_nonzero(np.less(self.bu, zero, out=viol))
                or np.count_nonzero(np.greater(self.bl, zero, out=viol))):
            self.warm = False
            self.z = None
            return unconstrained
        model = self.model
        if self.warm:  # DAQP keeps the last working set and its factorisation
            model.update(bupper=self.bu, blower=self.bl)
        else:  # an empty working set
            model.update(bupper=self.bu, blower=self.bl, sense=self.sense)
        z, _, flag, info = model.solve()
        self.solves += 1
        self.iterations = info["iterations"]
        if flag <= 0:
            self.fallbacks += 1
            # cut short, DAQP's working set is still dual feasible: the next cycle goes on from
            # it (a cold restart would be cut again, and again); after a failure it starts empty
            self.warm = flag in CUT_SHORT
            self.z = None
            return unconstrained
        self.warm = True
        self.z = z
        return unconstrained + self.scale0 * float(z[0])
