"""QP solvers for the MPC, chosen by name: OSQP set up once (the default), others through qpsolvers.

A solver is set up once with the constant matrices of :class:`~mpc_teleop.laws.qp.ProgressQp`, then
each cycle gets only the vectors (q, l, u). ``"osqp"`` keeps one OSQP workspace: ``update(q=, l=,
u=)`` and a warm start from the previous solution (its default). Any other name is a solver of
qpsolvers (daqp, proxqp, piqp, clarabel, quadprog, highs, ... where installed), called with the
problem rewritten as ``G z <= h, A z = b`` (rows with equal bounds become equalities; absent bounds
are dropped), which those interfaces rebuild each call: they are there to compare against.

An unknown or missing name raises :class:`~mpc_teleop.errors.SolverError` listing what is installed.
:meth:`QpSolver.solve` never raises: a failure is a :class:`QpResult` with ``found=False``.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..errors import SolverError
from .qp import INFINITY, ProgressQp, QpVectors

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class QpResult:
    """One solve.

    Attributes:
        found: a solution within the solver's tolerances was returned (and is finite).
        x: the decision vector z (nan when not found).
        status: the solver's status, as text.
        iterations: iterations the solver reports (0 when it reports none).
        solve_time: wall-clock time of the call, s.
    """

    found: bool
    x: FloatArray
    status: str
    iterations: int = 0
    solve_time: float = 0.0


@dataclass(frozen=True)
class OsqpSettings:
    """OSQP options used by the MPC (OSQP's own names; defaults chosen by measuring the first-input
    error against an exact solver, see docs/speed-laws.md).

    Attributes:
        eps_abs: absolute tolerance.
        eps_rel: relative tolerance.
        polish: refine with the active set found (gives near-exact first inputs).
        max_iter: iteration cap.
        time_limit: wall-clock cap of one solve, s (0: none).
        adaptive_rho: OSQP's step-size adaptation.
    """

    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    polish: bool = True
    max_iter: int = 4000
    time_limit: float = 0.0
    adaptive_rho: bool = True
    extra: dict[str, Any] = field(default_factory=dict)


class QpSolver(ABC):
    """A solver for the progress QP: set up once, then vectors each cycle."""

    name: str = "base"

    @abstractmethod
    def setup(self, qp: ProgressQp, vectors: QpVectors) -> None:
        """Take the constant matrices and a first set of vectors."""

    @abstractmethod
    def solve(self, vectors: QpVectors) -> QpResult:
        """Solve with new vectors; never raises."""


def _failed(status: str, n: int, t0: float, iterations: int = 0) -> QpResult:
    return QpResult(False, np.full(n, np.nan), status, iterations, time.perf_counter() - t0)


class OsqpSolver(QpSolver):
    """OSQP with a persistent workspace: ``update(q=, l=, u=)`` and warm start each cycle."""

    name = "osqp"

    def __init__(self, settings: OsqpSettings | None = None) -> None:
        import osqp

        self._osqp = osqp
        self.settings = settings or OsqpSettings()
        self._prob: Any = None
        self._n = 0

    def setup(self, qp: ProgressQp, vectors: QpVectors) -> None:
        s = self.settings
        prob = self._osqp.OSQP()
        extra = dict(s.extra)
        if s.time_limit > 0:
            extra["time_limit"] = s.time_limit
        prob.setup(
            qp.P,
            vectors.q,
            qp.A,
            vectors.lower,
            vectors.upper,
            verbose=False,
            eps_abs=s.eps_abs,
            eps_rel=s.eps_rel,
            polishing=s.polish,
            max_iter=s.max_iter,
            adaptive_rho=s.adaptive_rho,
            warm_starting=True,
            **extra,
        )
        self._prob = prob
        self._n = qp.n_var

    def solve(self, vectors: QpVectors) -> QpResult:
        t0 = time.perf_counter()
        if self._prob is None:
            return _failed("not set up", self._n, t0)
        try:
            self._prob.update(q=vectors.q, l=vectors.lower, u=vectors.upper)
            res = self._prob.solve(raise_error=False)  # the status is checked below
        except Exception as exc:  # a solver error is data here
            return _failed(f"error: {exc!r}", self._n, t0)
        status = str(res.info.status)
        solved = res.info.status_val in (1, 2)  # solved, solved inaccurate
        x = np.asarray(res.x, dtype=float) if res.x is not None else np.full(self._n, np.nan)
        found = bool(solved and x.shape == (self._n,) and np.all(np.isfinite(x)))
        return QpResult(found, x, status, int(res.info.iter), time.perf_counter() - t0)


class QpsolversSolver(QpSolver):
    """Any solver of qpsolvers, the problem rebuilt as ``G z <= h, A z = b`` each call."""

    def __init__(self, name: str, **options: Any) -> None:
        import qpsolvers

        self._qpsolvers = qpsolvers
        self.name = name
        self.options = options
        self._qp: ProgressQp | None = None
        self._dense = name in ("quadprog", "daqp")

    def setup(self, qp: ProgressQp, vectors: QpVectors) -> None:
        self._qp = qp
        self._A = qp.A.tocsr()
        self._A_dense = qp.A.toarray()
        self._P = qp.P_full.toarray() if self._dense else qp.P_full

    def problem(self, vectors: QpVectors) -> Any:
        """The qpsolvers ``Problem`` for these vectors."""
        lo, hi = vectors.lower, vectors.upper
        eq = np.abs(hi - lo) <= 1e-12 * np.maximum(1.0, np.abs(hi))
        up = (~eq) & (hi < INFINITY)
        dn = (~eq) & (lo > -INFINITY)
        a = self._A_dense if self._dense else self._A
        rows_g = [a[up], -a[dn]]
        if self._dense:
            g = np.vstack(rows_g)
            aeq = a[eq] if eq.any() else None
        else:
            g = sp.vstack(rows_g, format="csc")
            aeq = sp.csc_matrix(a[eq]) if eq.any() else None
        h = np.concatenate([hi[up], -lo[dn]])
        beq = hi[eq] if eq.any() else None
        return self._qpsolvers.Problem(self._P, vectors.q, g, h, aeq, beq)

    def solve(self, vectors: QpVectors) -> QpResult:
        t0 = time.perf_counter()
        n = self._qp.n_var if self._qp is not None else 0
        if self._qp is None:
            return _failed("not set up", n, t0)
        try:
            sol = self._qpsolvers.solve_problem(self.problem(vectors), solver=self.name, **self.options)
        except Exception as exc:
            return _failed(f"error: {exc!r}", n, t0)
        x = sol.x
        if x is None or not sol.found:
            return _failed("not solved", n, t0)
        x = np.asarray(x, dtype=float)
        found = bool(x.shape == (n,) and np.all(np.isfinite(x)))
        iters = _iterations(sol.extras)
        return QpResult(found, x, "solved" if found else "non-finite", iters, time.perf_counter() - t0)


def _iterations(extras: dict[str, Any]) -> int:
    for key in ("iter", "iterations", "nb_iter", "iterations_count"):
        value = extras.get(key)
        if isinstance(value, int | float) and math.isfinite(value):
            return int(value)
    info = extras.get("info")
    for key in ("iter", "iter_count"):
        value = getattr(info, key, None)
        if isinstance(value, int | float):
            return int(value)
    return 0


def installed_solvers() -> list[str]:
    """Names accepted by :func:`make_solver` on this machine: ``osqp`` first, then qpsolvers'."""
    names: list[str] = []
    try:
        import osqp  # noqa: F401

        names.append("osqp")
    except ImportError:
        pass
    try:
        import qpsolvers

        names += [s for s in sorted(qpsolvers.available_solvers) if s != "osqp"]
    except ImportError:
        pass
    return names


def make_solver(name: str, *, osqp: OsqpSettings | None = None, **options: Any) -> QpSolver:
    """The solver called ``name``.

    ``"osqp"`` is the persistent OSQP workspace (with ``osqp`` settings); ``"qpsolvers:osqp"`` is
    OSQP through qpsolvers (rebuilt each call, for comparison); any other name is looked up in
    qpsolvers. Raises :class:`SolverError` naming the installed solvers when ``name`` is unknown or
    not installed.
    """
    installed = installed_solvers()
    if name == "osqp" and "osqp" in installed:
        return OsqpSolver(osqp)
    inner = name.removeprefix("qpsolvers:")
    try:
        import qpsolvers

        available = set(qpsolvers.available_solvers)
    except ImportError:
        available = set()
    if inner in available and inner != "osqp" or name == "qpsolvers:osqp" and "osqp" in available:
        return QpsolversSolver(inner, **options)
    raise SolverError(
        f"unknown or missing QP solver '{name}' (installed: {', '.join(installed) or 'none'}; "
        "'qpsolvers:osqp' runs OSQP through qpsolvers)"
    )
