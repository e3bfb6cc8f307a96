"""QP back-ends for ``min 1/2 x^T H x + g^T x  s.t.  lb <= x <= ub,  G x <= h``.

* ``"daqp"`` (the default when installed, see :func:`default_solver`): one persistent
  ``daqp.Model`` (a dual active-set method for small dense problems), updated in place
  every step and warm-started from the previous active set. It solves the QP exactly (to
  rounding) for the active set it finds, in 1-3 iterations per control step, with no
  infeasibility heuristics that could misfire on a feasible problem, and plain C loops (the
  same bits whatever the memory alignment).
* ``"proxqp"``: one persistent, warm-started ``proxsuite.proxqp.dense.QP`` with box
  constraints, updated in place every step and re-initialised only when the number of
  variables or inequality rows changes. A warm-started solve that reports the problem
  infeasible is retried at once on the same object without initial guess (proxsuite 0.8.0
  can declare a feasible problem ``primal_infeasible`` when warm-started from a very
  different active set; ``tests/control/test_infeasibility.py`` replays such a case).
* ``"osqp"``: one persistent ``osqp.OSQP`` with a fixed sparsity pattern (dense upper
  triangle of ``H``, identity rows for the box, dense rows for ``G``), updated with
  ``update(Px, q, Ax, l, u)``, warm-started.
* any other name in ``qpsolvers.available_solvers``: ``qpsolvers.solve_problem`` (rebuilt
  every call: no warm start).

No back-end raises in :meth:`QPSolver.solve`: failures are reported in
:attr:`QPResult.status` (``"solved"`` on success). After a failure the persistent back-ends
forget their warm start, so that the next step starts from the same (cold) state in every
run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from dynamoma.kinematics.checks import all_finite

__all__ = [
    "QPResult",
    "QPSolver",
    "DAQPSolver",
    "ProxQPSolver",
    "OSQPSolver",
    "QpsolversSolver",
    "make_solver",
    "available_solvers",
    "default_solver",
]

_BIG = 1e20  # stands for infinity in the back-ends that want finite bounds
_DAQP_INF = 1e30  # DAQP's own infinity


@dataclass
class QPResult:
    """Outcome of one solve: ``x`` (``None`` on failure), ``status``, iterations, seconds."""

    x: np.ndarray | None
    status: str
    iterations: int = 0
    solve_time: float = 0.0
    #: The warm-started solve failed and this is the result of a cold retry.
    retried: bool = False

    @property
    def ok(self) -> bool:
        return self.status == "solved" and self.x is not None


class QPSolver:
    """Base class; ``solve(H, g, lb, ub, G, h)`` never raises (see the module docstring)."""

    name = "qp"

    def __init__(self, eps_abs: float = 1e-9, eps_rel: float = 0.0, max_iter: int = 1000, warm_start: bool = True) -> None:
        self.eps_abs, self.eps_rel, self.max_iter, self.warm_start = eps_abs, eps_rel, max_iter, warm_start

    def solve(self, H, g, lb, ub, G=None, h=None) -> QPResult:
        """Solve; ``x`` of the result is a new array (the caller may keep it)."""
        t0 = time.perf_counter()
        try:
            res = self._solve(H, g, lb, ub, G, h)
        except Exception as exc:  # a back-end error must not escape into the control loop
            self.reset()
            res = QPResult(None, f"error: {type(exc).__name__}: {exc}")
        res.solve_time = time.perf_counter() - t0
        x = res.x
        if x is not None and not all_finite(x):
            self.reset()
            res.x, res.status = None, "error: non-finite solution"
        return res

    def _solve(self, H, g, lb, ub, G, h) -> QPResult:
        raise NotImplementedError

    def reset(self) -> None:
        """Forget the warm start (and the persistent problem)."""


class ProxQPSolver(QPSolver):
    """Persistent dense ProxQP with box constraints (see the module docstring)."""

    name = "proxqp"

    def __init__(self, **kw) -> None:
        super().__init__(**kw)
        from proxsuite import proxqp

        self._proxqp = proxqp
        self._qp = None
        self._dims: tuple[int, int] | None = None
        self._C = self._l = None
        self._solved = proxqp.QPSolverOutput.PROXQP_SOLVED
        self._false_certificates = (
            proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE,
            proxqp.QPSolverOutput.PROXQP_DUAL_INFEASIBLE,
        )
        self._status_names = {
            proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED: "max_iter_reached",
            proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE: "primal_infeasible",
            proxqp.QPSolverOutput.PROXQP_DUAL_INFEASIBLE: "dual_infeasible",
            proxqp.QPSolverOutput.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: "closest_primal_feasible",
            proxqp.QPSolverOutput.PROXQP_NOT_RUN: "not_run",
        }

    def reset(self) -> None:
        self._qp, self._dims, self._C = None, None, None

    def _solve(self, H, g, lb, ub, G, h):
        # proxsuite takes +-inf bounds as they are.
        n = H.shape[0]
        m = 0 if G is None else G.shape[0]
        if m == 0:
            C = l = u = None
        else:
            C, u = G, h
            if self._l is None or self._l.shape[0] != m:
                self._l = np.full(m, -np.inf)
            l = self._l
        if self._qp is None or self._dims != (n, m):
            qp = self._proxqp.dense.QP(n, 0, m, True)
            s = qp.settings
            s.eps_abs, s.eps_rel, s.max_iter = self.eps_abs, self.eps_rel, self.max_iter
            s.verbose = False
            qp.init(H, g, None, None, C, l, u, lb, ub)
            self._qp, self._dims, self._C = qp, (n, m), C
            qp.solve()
            # Warm start only once a previous result exists (proxsuite 0.8.0 crashes when
            # WARM_START_WITH_PREVIOUS_RESULT is set before the first solve).
            if self.warm_start:
                s.initial_guess = self._proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        else:
            qp = self._qp
            if C is not None and C is self._C:
                C = None  # the same (constant) rows as last time: no need to copy them again
            else:
                self._C = C
            qp.update(H, g, None, None, C, l, u, lb, ub, update_preconditioner=False)
            qp.solve()
        info = qp.results.info
        retried = False
        if info.status in self._false_certificates and self.warm_start:
            # A warm start from a very different active set can end in a false
            # infeasibility certificate: solve again from scratch, on the same object.
            s = qp.settings
            s.initial_guess = self._proxqp.InitialGuess.NO_INITIAL_GUESS
            qp.solve()
            s.initial_guess = self._proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            info, retried = qp.results.info, True
        if info.status != self._solved:
            self.reset()  # do not warm-start from a failed iterate
            return QPResult(None, self._status_names.get(info.status, str(info.status)), int(info.iter), retried=retried)
        return QPResult(qp.results.x.copy(), "solved", int(info.iter), retried=retried)


class DAQPSolver(QPSolver):
    """Persistent DAQP model, warm-started from the previous active set (see the module
    docstring).

    The box ``lb <= x <= ub`` is DAQP's simple bounds, ``G x <= h`` its general rows
    (lower side ``-inf``); infinite bounds become DAQP's ``1e30``. ``eps_abs`` is DAQP's
    primal feasibility tolerance (how far outside a bound the answer may end, before the
    controller clips it); ``max_iter`` its iteration limit.
    """

    name = "daqp"

    def __init__(self, **kw) -> None:
        super().__init__(**kw)
        import daqp

        self._daqp = daqp
        self._model = None
        self._dims: tuple[int, int] | None = None
        self._G = None
        self._bu = self._bl = self._sense = None

    def reset(self) -> None:
        self._model, self._dims, self._G = None, None, None

    def _bounds(self, lb, ub, h, n, m):
        # Only +inf upper and -inf lower bounds occur in the controller's problems (an
        # infinite bound on the wrong side is infeasible and stays so as +-1e30).
        bu, bl = self._bu, self._bl
        np.minimum(ub, _DAQP_INF, out=self._bu_x)
        np.maximum(lb, -_DAQP_INF, out=self._bl_x)
        if m:
            np.minimum(h, _DAQP_INF, out=self._bu_g)
        return bu, bl

    def _solve(self, H, g, lb, ub, G, h):
        n = H.shape[0]
        m = 0 if G is None else G.shape[0]
        if self._model is None or self._dims != (n, m) or not self.warm_start:
            from ctypes import c_int

            self._bu, self._bl = np.empty(n + m), np.full(n + m, -_DAQP_INF)
            self._bu_x, self._bl_x, self._bu_g = self._bu[:n], self._bl[:n], self._bu[n:]
            self._sense = np.zeros(n + m, dtype=c_int)
            bu, bl = self._bounds(lb, ub, h, n, m)
            A = _writable(G) if m else np.zeros((0, n))
            model = self._daqp.Model()
            model.settings = {"primal_tol": self.eps_abs, "iter_limit": self.max_iter}
            flag, _ = model.setup(np.ascontiguousarray(H), np.ascontiguousarray(g), A, bu, bl, self._sense)
            if flag < 0:
                return QPResult(None, f"setup_failed_{flag}")
            self._model, self._dims, self._G = model, (n, m), G
        else:
            bu, bl = self._bounds(lb, ub, h, n, m)
            A = None
            if m and G is not self._G:
                A = _writable(G)
                self._G = G
            self._model.update(H=H, f=g, A=A, bupper=bu, blower=bl)
        x, _, flag, info = self._model.solve()
        if flag <= 0:
            self.reset()
            return QPResult(None, _DAQP_STATUS.get(flag, f"exitflag_{flag}"), int(info["iterations"]))
        # daqp returns a new float array on every solve: no copy needed.
        return QPResult(np.asarray(x, dtype=float), "solved", int(info["iterations"]))


def _writable(G: np.ndarray) -> np.ndarray:
    """``G`` as a C-contiguous, writable float array (daqp's buffers must be writable; the
    controller's constant rows are read-only): a copy only where needed."""
    G = np.ascontiguousarray(G, dtype=float)
    return G if G.flags.writeable else G.copy()


_DAQP_STATUS = {
    -1: "primal_infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "max_iter_reached",
    -5: "nonconvex",
    -6: "initial_active_set_infeasible",
}


class OSQPSolver(QPSolver):
    """Persistent OSQP with a fixed sparsity pattern (see the module docstring).

    OSQP is a first-order method: its tolerances are floored at 1e-7 (the default
    tolerance ends about 1e-4 outside the limits, pink issue 163) and the controller then
    clips the solution into the box limits. Polishing is off: osqp 1.1.3 prints a line
    on every solve where it finds nothing to polish, whatever ``verbose`` says.
    """

    name = "osqp"

    def __init__(self, **kw) -> None:
        super().__init__(**kw)
        import osqp
        import scipy.sparse as sp

        self._osqp, self._sp = osqp, sp
        self._solver = None
        self._dims: tuple[int, int] | None = None

    def reset(self) -> None:
        self._solver, self._dims = None, None

    def _structure(self, n: int, m: int) -> None:
        sp = self._sp
        # P: dense upper triangle, column-major.
        rows = [i for j in range(n) for i in range(j + 1)]
        cols = [j for j in range(n) for _ in range(j + 1)]
        self._triu = (np.array(rows), np.array(cols))
        P = sp.csc_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
        P.sort_indices()
        # A = [I_n; G]: per column j, rows [j, n .. n+m-1].
        indptr = np.arange(0, (m + 1) * n + 1, m + 1)
        indices = np.concatenate([np.concatenate([[j], n + np.arange(m)]) for j in range(n)]).astype(np.int64)
        A = sp.csc_matrix((np.ones(len(indices)), indices, indptr), shape=(n + m, n))
        self._P, self._A = P, A

    def _ax(self, G: np.ndarray | None, n: int, m: int) -> np.ndarray:
        blk = np.ones((m + 1, n))
        if m:
            blk[1:] = G
        return blk.T.reshape(-1) if m else np.ones(n)

    def _solve(self, H, g, lb, ub, G, h):
        n = H.shape[0]
        m = 0 if G is None else G.shape[0]
        Px = H[self._triu] if self._dims == (n, m) else None
        l = np.concatenate([np.maximum(lb, -_BIG), np.full(m, -_BIG)])
        u = np.concatenate([np.minimum(ub, _BIG), np.minimum(h, _BIG) if m else []])
        if self._solver is None or self._dims != (n, m):
            self._structure(n, m)
            P, A = self._P.copy(), self._A.copy()
            P.data[:] = H[self._triu]
            A.data[:] = self._ax(G, n, m)
            s = self._osqp.OSQP()
            eps = max(self.eps_abs, 1e-7)
            s.setup(
                P, g, A, l, u, verbose=False, eps_abs=eps, eps_rel=max(self.eps_rel, 1e-7),
                max_iter=max(self.max_iter, 4000), polishing=False, warm_starting=self.warm_start,
            )
            self._solver, self._dims = s, (n, m)
        else:
            self._solver.update(Px=Px, q=g, Ax=self._ax(G, n, m), l=l, u=u)
        r = self._solver.solve(raise_error=False)
        st = self._osqp.SolverStatus
        if r.info.status_val != st.OSQP_SOLVED:
            name = str(r.info.status).replace(" ", "_").lower()
            self.reset()
            return QPResult(None, name, int(r.info.iter))
        return QPResult(np.array(r.x, dtype=float), "solved", int(r.info.iter))


class QpsolversSolver(QPSolver):
    """Any back-end of ``qpsolvers`` by name (no persistence, no warm start)."""

    def __init__(self, name: str, **kw) -> None:
        super().__init__(**kw)
        import qpsolvers

        self._qps = qpsolvers
        self.name = self.backend = name

    def _solve(self, H, g, lb, ub, G, h):
        prob = self._qps.Problem(H, g, G, h, lb=lb, ub=ub)
        sol = self._qps.solve_problem(prob, solver=self.backend)
        if not sol.found or sol.x is None:
            return QPResult(None, "not_found")
        return QPResult(np.asarray(sol.x, dtype=float), "solved")


def _has_daqp() -> bool:
    try:
        import daqp  # noqa: F401
    except ImportError:
        return False
    return True


def default_solver() -> str:
    """The back-end that ``SolverConfig(name="auto")`` picks: ``"daqp"`` when the ``daqp``
    package is installed (``pip install 'dynamoma[fast]'``), else ``"proxqp"``."""
    return "daqp" if _has_daqp() else "proxqp"


def available_solvers() -> list[str]:
    """Names accepted by :func:`make_solver` (besides ``"auto"``)."""
    names = ["proxqp", "osqp"] + (["daqp"] if _has_daqp() else [])
    try:
        import qpsolvers

        names += [s for s in qpsolvers.available_solvers if s not in names]
    except ImportError:  # pragma: no cover - qpsolvers is a dependency
        pass
    return names


def make_solver(name: str = "auto", **settings) -> QPSolver:
    """The back-end called ``name``: ``"auto"`` (:func:`default_solver`), ``"daqp"``,
    ``"proxqp"``, ``"osqp"`` (persistent), any other installed ``qpsolvers`` back-end, or
    ``"qpsolvers:<name>"`` to force the (rebuilt every step) ``qpsolvers`` wrapper of any
    back-end. Unknown names raise ``ValueError`` listing the installed ones."""
    key = name.lower()
    if key == "auto":
        key = default_solver()
    if key == "proxqp":
        return ProxQPSolver(**settings)
    if key == "osqp":
        return OSQPSolver(**settings)
    if key == "daqp" and _has_daqp():
        return DAQPSolver(**settings)
    names = available_solvers()
    sub = key.split(":", 1)[1] if key.startswith("qpsolvers:") else key
    if sub not in names:
        raise ValueError(f"unknown or uninstalled QP solver {name!r}; available: {['auto', *names]} (or 'qpsolvers:<name>')")
    solver = QpsolversSolver(sub, **settings)
    solver.name = key
    return solver
