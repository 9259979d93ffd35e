"""QP solvers for the MPC, chosen by name: daqp set up once (the default), OSQP set up once, others
through qpsolvers.

A solver is set up once with the constant matrices of :class:`~mpc_teleop.laws.qp.ProgressQp`, then
each cycle gets only the vectors (q, l, u). ``"daqp"`` keeps one DAQP workspace (a dual active-set
method, exact at its final active set): ``update(f=, bupper=, blower=)`` and a solve that starts
from the previous step's active set. ``"osqp"`` keeps one OSQP workspace: ``update(q=, l=, u=)`` and a
warm start from the previous solution (solved again from zero when the warm start reaches its
own, lower iteration cap). Any other name is a solver of qpsolvers (proxqp, piqp,
clarabel, quadprog, highs, ... where installed; ``qpsolvers:daqp`` and ``qpsolvers:osqp`` for those
two), called with the variable-bound rows as ``lb <= z <= ub`` and the others as ``G z <= h``, which
those interfaces rebuild each call: they are there to compare against. All of them solve the same
condensed, strictly convex problem.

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
from ..records import fast_frozen
from .qp import INFINITY, ProgressQp, QpVectors

FloatArray = NDArray[np.float64]


@fast_frozen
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
        max_iter: iteration cap of a start from zero (the retry below).
        warm_max_iter: iteration cap of the warm start from the previous solution; a warm start
            that reaches it without converging is dropped and the QP solved again from zero
            (x = y = 0, rho back to its initial value) with ``max_iter``: at rest against the
            boundary a warm start can stall at any cap, where the start from zero converges
            (in a few hundred to a few thousand iterations on the braking profiles' stalls).
            ``warm_max_iter >= max_iter``: no retry.
        time_limit: wall-clock cap of one solve, s (0: none).
        adaptive_rho: OSQP's step-size adaptation.
    """

    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    polish: bool = True
    max_iter: int = 4000
    warm_max_iter: int = 500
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
        self._warm_cap = min(self.settings.warm_max_iter, self.settings.max_iter)
        self._rho = 0.1  # OSQP's initial rho, read at setup
        self.cold_retries = 0  # warm starts dropped for a start from zero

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
            max_iter=self._warm_cap,
            adaptive_rho=s.adaptive_rho,
            warm_starting=True,
            **extra,
        )
        self._prob = prob
        self._n = qp.n_var
        self._rho = float(prob.settings.rho)

    def solve(self, vectors: QpVectors) -> QpResult:
        t0 = time.perf_counter()
        if self._prob is None:
            return _failed("not set up", self._n, t0)
        prob = self._prob
        try:
            prob.update(q=vectors.q, l=vectors.lower, u=vectors.upper)
            res = prob.solve(raise_error=False)  # the status is checked below
            iterations = int(res.info.iter)
            stalled = res.info.status_val != 1 and iterations >= self._warm_cap
            if stalled and self._warm_cap < self.settings.max_iter:
                res = self._solve_cold()
                iterations += int(res.info.iter)
        except Exception as exc:  # a solver error is data here
            return _failed(f"error: {exc!r}", self._n, t0)
        status = str(res.info.status)
        solved = res.info.status_val in (1, 2)  # solved, solved inaccurate
        x = np.asarray(res.x, dtype=float) if res.x is not None else np.full(self._n, np.nan)
        found = bool(solved and x.shape == (self._n,) and np.all(np.isfinite(x)))
        return QpResult(found, x, status, iterations, time.perf_counter() - t0)

    def _solve_cold(self) -> Any:
        """The same QP from x = y = 0 and the initial rho, up to ``max_iter`` iterations (then the
        warm cap again for the next cycle's warm start)."""
        prob = self._prob
        self.cold_retries += 1
        prob.warm_start(x=np.zeros(self._n), y=np.zeros(prob.m))
        prob.update_settings(rho=self._rho, max_iter=self.settings.max_iter)
        try:
            return prob.solve(raise_error=False)
        finally:
            prob.update_settings(max_iter=self._warm_cap)


class QpsolversSolver(QpSolver):
    """Any solver of qpsolvers, the problem rebuilt as ``lb <= z <= ub, G z <= h`` each call."""

    def __init__(self, name: str, **options: Any) -> None:
        import qpsolvers

        self._qpsolvers = qpsolvers
        self.name = name
        self.options = options
        self._qp: ProgressQp | None = None
        self._dense = name in ("quadprog", "daqp")

    def setup(self, qp: ProgressQp, vectors: QpVectors) -> None:
        self._qp = qp
        nb = qp.layout.bounds
        self._G_dense = qp.A_dense[nb:]
        self._G = sp.csr_matrix(self._G_dense)
        self._P = qp.H if self._dense else sp.csc_matrix(qp.H)

    def problem(self, vectors: QpVectors) -> Any:
        """The qpsolvers ``Problem`` for these vectors."""
        if self._qp is None:
            raise SolverError("solver not set up")
        nb = self._qp.layout.bounds
        lo, hi = vectors.lower[nb:], vectors.upper[nb:]
        up = hi < INFINITY
        dn = lo > -INFINITY
        g_all = self._G_dense if self._dense else self._G
        if self._dense:
            g = np.vstack([g_all[up], -g_all[dn]])
        else:
            g = sp.vstack([g_all[up], -g_all[dn]], format="csc")
        h = np.concatenate([hi[up], -lo[dn]])
        lb = vectors.lower[:nb]
        ub = np.where(vectors.upper[:nb] < INFINITY, vectors.upper[:nb], np.inf)
        return self._qpsolvers.Problem(self._P, vectors.q, g, h, lb=lb, ub=ub)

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


class DaqpSolver(QpSolver):
    """DAQP with a persistent workspace: the variable-bound rows as simple bounds, the others as
    general rows; each cycle ``update(f=, bupper=, blower=)`` (H and A stay factored) and a solve
    that starts from the previous active set.

    Args:
        iteration_limit: active-set changes allowed in one solve.
        time_limit: wall-clock cap of one solve, s (0: none).
    """

    name = "daqp"

    def __init__(self, iteration_limit: int = 1000, time_limit: float = 0.0) -> None:
        import daqp

        self._daqp = daqp
        self.iteration_limit = iteration_limit
        self.time_limit = time_limit
        self._model: Any = None
        self._n = 0
        self._lower: FloatArray | None = None

    def setup(self, qp: ProgressQp, vectors: QpVectors) -> None:
        model = self._daqp.Model()
        a = np.ascontiguousarray(qp.A_dense[qp.layout.bounds :])
        sense = np.zeros(qp.m, dtype=np.int32)
        flag, _ = model.setup(np.ascontiguousarray(qp.H), vectors.q, a, vectors.upper, vectors.lower, sense)
        if flag < 0:
            raise SolverError(f"daqp could not set up the QP (exit flag {flag})")
        model.settings = {"iter_limit": self.iteration_limit, "time_limit": self.time_limit}
        self._model = model
        self._n = qp.n_var
        self._lower = vectors.lower if _contiguous(vectors.lower) else None  # the buffer it reads

    def solve(self, vectors: QpVectors) -> QpResult:
        t0 = time.perf_counter()
        if self._model is None:
            return _failed("not set up", self._n, t0)
        try:
            # H, f, A, bupper, blower. The model keeps pointers to the buffers it was given (not
            # copies) and recomputes its bounds from both whenever the upper ones are passed: the
            # lower buffer it reads already is not passed again
            lower = vectors.lower
            if lower is self._lower:
                flag = self._model.update(None, vectors.q, None, vectors.upper)
            else:
                flag = self._model.update(None, vectors.q, None, vectors.upper, lower)
                self._lower = lower if _contiguous(lower) else None
            if flag < 0:
                return _failed(f"update refused ({flag})", self._n, t0)
            x, _, exitflag, info = self._model.solve()
        except Exception as exc:  # a solver error is data here
            return _failed(f"error: {exc!r}", self._n, t0)
        iters = info["iterations"]
        # 1: optimal; 2: soft optimal (not used here); anything else (infeasible, cycling, limits) fails
        if exitflag != 1:
            return _failed(_DAQP_STATUS.get(exitflag, f"exit flag {exitflag}"), self._n, t0, iters)
        if not (type(x) is np.ndarray and x.dtype == np.float64):  # daqp returns a float64 array
            x = np.asarray(x, dtype=float)
        found = x.shape == (self._n,) and _all_finite(x)
        return QpResult(found, x, "solved" if found else "non-finite", iters, time.perf_counter() - t0)


def _contiguous(a: object) -> bool:
    """A C-ordered float64 array: daqp takes it as it is (a pointer to it, no copy)."""
    return type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous


def _all_finite(x: FloatArray) -> bool:
    """Every entry finite: a finite sum says so in one reduction (inf and NaN propagate into it)."""
    return math.isfinite(float(x.sum())) or bool(np.all(np.isfinite(x)))


#: DAQP's exit flags (its documentation, "parameters")
_DAQP_STATUS = {
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "non-convex",
    -6: "initial working set overdetermined",
    -7: "time limit",
}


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
    """Names accepted by :func:`make_solver` on this machine: the persistent ``daqp`` and ``osqp``
    first, then qpsolvers' (its ``daqp`` and ``osqp`` as ``qpsolvers:daqp``, ``qpsolvers:osqp``)."""
    names: list[str] = []
    for module in _PERSISTENT:
        try:
            __import__(module)
        except ImportError:
            continue
        names.append(module)
    try:
        import qpsolvers

        names += [s for s in sorted(qpsolvers.available_solvers) if s not in _PERSISTENT]
    except ImportError:
        pass
    return names


_PERSISTENT = ("daqp", "osqp")


def make_solver(name: str, *, osqp: OsqpSettings | None = None, **options: Any) -> QpSolver:
    """The solver called ``name``.

    ``"daqp"`` and ``"osqp"`` are persistent workspaces (``osqp`` settings for the latter);
    ``"qpsolvers:daqp"`` and ``"qpsolvers:osqp"`` run them through qpsolvers (rebuilt each call, for
    comparison); any other name is looked up in qpsolvers. Raises :class:`SolverError` naming the
    installed solvers when ``name`` is unknown or not installed.
    """
    installed = installed_solvers()
    if name == "daqp" and "daqp" in installed:
        return DaqpSolver(**options)
    if name == "osqp" and "osqp" in installed:
        return OsqpSolver(osqp)
    inner = name.removeprefix("qpsolvers:")
    try:
        import qpsolvers

        available = set(qpsolvers.available_solvers)
    except ImportError:
        available = set()
    if inner in available and (inner not in _PERSISTENT or name != inner):
        return QpsolversSolver(inner, **options)
    raise SolverError(
        f"unknown or missing QP solver '{name}' (installed: {', '.join(installed) or 'none'}; "
        "'qpsolvers:daqp' and 'qpsolvers:osqp' run those through qpsolvers)"
    )
