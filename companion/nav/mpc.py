"""Model predictive controller of eq. 8-15 (Barreno, Parras, Zazo 2023) on PIQP.

Problem (eq. 8 with the paper's N0, Q, R and boxes of Section 4.1.3, plus two additions)::

    min   sum_{k=1..N} (s_k - s_ref)^T Q (s_k - s_ref) + sum_{k=0..N-1} u_k^T R u_k
          + sum_{k=1..N} sum_i (rho1 sigma_{k,i} + rho2 sigma_{k,i}^2)
    s.t.  s_{k+1} = A s_k + B u_k + c_k                    k = 0..N-1,  s_0 = state0
          lo_i - sigma_{k,i} <= s_{k,i} <= hi_i + sigma_{k,i},  sigma >= 0   k = 1..N  (soft box)
          |u_{k,j}| <= input_bound_j                                 (hard input box)

* ``s_ref = (north, east, 0, 0)`` is the goal (:meth:`MpcController.set_goal`; the origin by
  default, the paper's target).  It enters the QP's linear cost only (``c_s = -2 Q s_ref`` per
  stage); the constant ``s_ref^T Q s_ref`` is left out of the solver's objective.
* The box is the operating area in world coordinates for the positions (``area``: north and
  east ``[lo, hi]``; without one, ``|x|, |y| <= state_bound[0:2]``) and ``|v| <= state_bound[2:]``.

* ``c_k`` (``offset``, shape ``(N, 4)``) is an affine term per prediction step: zero in the paper;
  the offset-free variant passes the estimated disturbance ``d(s)`` there.
* The state box is softened with one slack per bound per step (an exact L1 penalty plus a small
  quadratic): the hard box of eq. 15 is infeasible for some states even inside the initial-state
  box (e.g. x = -9.8 m, vx = -1.9 m/s cannot brake in time), and with disturbances.  With the
  paper's model the largest multiplier of the hard state rows (DAQP duals, over the initial-state
  box and its corners) is about 3.0e3 in eq. 8 cost units, so ``rho1 = 1e4`` makes the penalty
  exact: when the hard box is feasible with multipliers below ``rho1`` the slacks are zero (to
  solver tolerance, ~1e-10) and the solution is that of eq. 15.  ``rho2 > 0`` keeps the Hessian
  positive definite (needed by DAQP on the exported QP) and makes the slacks unique when the box
  cannot be held.  The objective is eq. 8 itself (eq. 15 is half of it minus a constant: same
  minimiser).

Formulation: the sparse non-condensed QP, stage-wise variables ``[u_k, s_k+1, sigma_k+1]``
with PIQP's ``sparse_ldlt`` KKT solver, chosen by measurement against the multistage KKT and the
dense condensed forms (``docs/performance.md``, ``benchmarks/mpc_timing.py``).  The dense solver
pays ``O(n^2 m)`` per iteration for ``G^T W G`` and the slacks triple n, while the banded sparse
KKT grows linearly in the horizon; the dense condensed form with the hard box of eq. 15 cannot
hold the soft box at all.  P is built as a true diagonal: a ``scipy.sparse.block_diag`` of dense
blocks stores their zeros, and PIQP's sparse KKT then treats P as dense (over 20x slower).

PIQP facts this module relies on: no warm start, no time limit, and ``update()`` with a
changed dimension or pattern corrupts the solver silently.  Therefore:

* :meth:`MpcController.set_model` builds every matrix and calls ``setup`` on a *fresh* solver; the
  sparsity pattern is fixed (every entry of the A and B blocks is stored, zeros included), so the
  solve time does not depend on which entries an identified model happens to zero (for the
  paper's sparse A, B this costs ~10% against storing only its non-zeros).
* :meth:`MpcController.solve` changes one vector only: ``state0`` and ``offset`` enter the
  right-hand side ``b`` of the dynamics equalities (``b_0 = A s0 + c_0``, ``b_k = c_k``); shapes
  are checked here (``ShapeError``) before anything reaches PIQP.  A new goal changes the cost
  vector ``c`` too, passed to the solver with the next ``update`` (no re-factorisation).
* The solve is budgeted by ``max_iter`` and timed with ``time.perf_counter`` around
  ``update + solve``; ``deadline_missed`` reports ``solve_time_s > time_budget_s`` (a solved but
  late solution is still used: waiting is already paid for and the stale plan is worse).
* Anything but ``PIQP_SOLVED`` (early-stopped interior-point iterates are not usable: they even
  break the input box) falls back to the previous plan shifted by one step (``u_1..u_{N-1}``, then
  the last one repeated), clipped to the input box; zero if there is no previous plan.  Non-finite
  ``state0`` / ``offset`` fall back without running the solver.

Tolerances: PIQP's default relative duality-gap tolerance (1e-9) is loose for ``u_0`` here: the
objective carries the unavoidable cost of the free response (up to ~2e5 near the box edge) while
the cost is flat along slow input directions (smallest Hessian eigenvalue ~0.2), so a few states
get ``u_0`` errors near 1e-3 against an exact active-set solver (DAQP).  The default here is
1e-14, about one extra iteration per 10x (the measurement is in ``docs/performance.md``).

Size: one module on purpose. The QP's variable layout, its assembly and the solve share the
index arithmetic of the stage-ordered form; split up, a change of the layout would have to be
made in several files at once.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import piqp

if TYPE_CHECKING:
    import scipy.sparse as sp

from companion.errors import CompanionError, ConfigError, ShapeError
from companion.nav.model import N_INPUT, N_STATE
from companion.nav.navigation import AreaConfig, goal_state

__all__ = [
    "MpcSettings",
    "MpcStatus",
    "FallbackReason",
    "MpcResult",
    "DenseQP",
    "MpcController",
    "MpcNotReady",
    "PreparedModel",
]

#: Variables per stage of the sparse QP: ``[u_k (2), s_{k+1} (4), sigma_{k+1} (4)]``.
_STAGE = N_INPUT + 2 * N_STATE
_U = slice(0, N_INPUT)
_S = slice(N_INPUT, N_INPUT + N_STATE)
_SIG = slice(N_INPUT + N_STATE, _STAGE)


class MpcNotReady(CompanionError, RuntimeError):
    """:meth:`MpcController.solve` or :meth:`MpcController.export_qp` called before a model."""


class MpcStatus(enum.StrEnum):
    """Outcome of one :meth:`MpcController.solve`; the value is the name used in logs."""

    SOLVED = "solved"
    FALLBACK = "fallback"


class FallbackReason(enum.StrEnum):
    """Why a solve fell back to the shifted previous plan."""

    MAX_ITER = "max_iter"
    PRIMAL_INFEASIBLE = "primal_infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"
    NUMERICS = "numerics"
    UNSOLVED = "unsolved"
    INVALID_SETTINGS = "invalid_settings"
    NONFINITE_STATE = "nonfinite_state"
    NONFINITE_OFFSET = "nonfinite_offset"
    NONFINITE_SOLUTION = "nonfinite_solution"
    INPUT_BOX_VIOLATION = "input_box_violation"


_PIQP_REASONS: dict[str, FallbackReason] = {
    "PIQP_MAX_ITER_REACHED": FallbackReason.MAX_ITER,
    "PIQP_PRIMAL_INFEASIBLE": FallbackReason.PRIMAL_INFEASIBLE,
    "PIQP_DUAL_INFEASIBLE": FallbackReason.DUAL_INFEASIBLE,
    "PIQP_NUMERICS": FallbackReason.NUMERICS,
    "PIQP_UNSOLVED": FallbackReason.UNSOLVED,
    "PIQP_INVALID_SETTINGS": FallbackReason.INVALID_SETTINGS,
}

#: ``solver_status`` when PIQP was not called (non-finite inputs).
NOT_RUN = "not_run"


def _float_tuple(name: str, value: object, length: int) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in value)  # type: ignore[union-attr]
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be {length} numbers, got {value!r}") from exc
    if len(out) != length:
        raise ConfigError(f"{name} must have {length} values, got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise ConfigError(f"{name} must be finite, got {out}")
    return out


#: The longest horizon accepted (steps): 50 s at the paper's 0.1 s, 25× its 20 steps.
MAX_HORIZON = 500


def _positive(name: str, value: object, *, integer: bool = False) -> float | int:
    if isinstance(value, bool) or (integer and not isinstance(value, int | np.integer)):
        raise ConfigError(f"{name} must be a positive integer, got {value!r}")
    try:
        num = int(value) if integer else float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a positive number, got {value!r}") from exc
    if not (math.isfinite(num) and num > 0):
        raise ConfigError(f"{name} must be positive and finite, got {value!r}")
    return num


@dataclass(frozen=True)
class MpcSettings:
    """MPC configuration; defaults are the paper's (Section 4.1.3) where it gives one.

    ``q_diag`` / ``r_diag`` are the diagonals of Q (eq. 35, state order x, y, vx, vy) and R;
    ``state_bound`` / ``input_bound`` the half-widths of the symmetric boxes (m, m, m/s, m/s and
    m/s^2).  The ``eps_*`` fields are PIQP's termination tolerances.
    """

    horizon: int = 20
    q_diag: tuple[float, float, float, float] = (100.0, 100.0, 1.0, 1.0)
    r_diag: tuple[float, float] = (0.1, 0.1)
    state_bound: tuple[float, float, float, float] = (10.0, 10.0, 2.0, 2.0)
    input_bound: tuple[float, float] = (2.0, 2.0)
    slack_linear_penalty: float = 1.0e4
    slack_quadratic_penalty: float = 1.0
    max_iter: int = 50
    time_budget_s: float = 0.05
    eps_abs: float = 1e-8
    eps_rel: float = 1e-9
    eps_duality_gap_abs: float = 1e-10
    eps_duality_gap_rel: float = 1e-14
    #: A solved ``u`` outside the input box by more than this is treated as a solver failure;
    #: smaller overshoot (interior-point tolerance, ~1e-9) is clipped away.
    input_box_tolerance: float = 1e-6

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "horizon", _positive("horizon", self.horizon, integer=True))
        if self.horizon > MAX_HORIZON:  # 100,000 hung while building the QP; 2,000 solves in 75 ms
            raise ConfigError(
                f"horizon must be at most {MAX_HORIZON} steps, got {self.horizon}"
            )
        set_(self, "max_iter", _positive("max_iter", self.max_iter, integer=True))
        q = _float_tuple("q_diag", self.q_diag, N_STATE)
        if any(v < 0 for v in q):
            raise ConfigError(f"q_diag must be non-negative, got {q}")
        set_(self, "q_diag", q)
        r = _float_tuple("r_diag", self.r_diag, N_INPUT)
        if any(v <= 0 for v in r):
            raise ConfigError(f"r_diag must be positive, got {r}")
        set_(self, "r_diag", r)
        for name, length in (("state_bound", N_STATE), ("input_bound", N_INPUT)):
            vals = _float_tuple(name, getattr(self, name), length)
            if any(v <= 0 for v in vals):
                raise ConfigError(f"{name} must be positive, got {vals}")
            set_(self, name, vals)
        for name in (
            "slack_linear_penalty",
            "slack_quadratic_penalty",
            "time_budget_s",
            "eps_abs",
            "eps_rel",
            "eps_duality_gap_abs",
            "eps_duality_gap_rel",
            "input_box_tolerance",
        ):
            set_(self, name, _positive(name, getattr(self, name)))


@dataclass(frozen=True)
class MpcResult:
    """One MPC decision.

    ``plan_u`` is ``(N, 2)`` (``u_0..u_{N-1}``, all inside the input box) and ``u0 = plan_u[0]``.
    ``plan_s`` is ``(N + 1, 4)``: row 0 is ``state0`` and row k the predicted ``s_k`` (the QP's
    state variables when solved; the model rolled forward with the fallback plan otherwise; NaN
    when ``state0`` or ``offset`` was not finite).  ``max_slack`` is the largest state-box
    violation of the plan (the QP's slacks when solved, clipped at 0; NaN when unknown).
    ``solve_time_s`` is the wall time of PIQP ``update + solve`` (0 when not run) and
    ``total_time_s`` the whole :meth:`MpcController.solve` call.
    """

    found: bool
    u0: np.ndarray
    plan_u: np.ndarray
    plan_s: np.ndarray
    status: MpcStatus
    solver_status: str
    iterations: int
    solve_time_s: float
    fallback_reason: FallbackReason | None
    deadline_missed: bool
    max_slack: float
    total_time_s: float = 0.0


@dataclass(frozen=True)
class DenseQP:
    """The controller's current QP, condensed (states eliminated), for reference solvers::

        min 1/2 z^T P z + c^T z + constant   s.t.  h_l <= G z <= h_u,  x_l <= z <= x_u

    ``z = [u_0 .. u_{N-1}, sigma_1 .. sigma_N]`` (``u_k`` 2 values, ``sigma_k`` 4 values, one per
    state bound of step k) or ``z = u`` only when ``n_slack == 0`` (hard state box, eq. 15).
    Infinite entries of ``h_l`` / ``h_u`` / ``x_u`` mean "no bound".  The objective value
    (including ``constant``) is the eq. 8 cost plus the slack penalties; the minimiser is that of
    the controller's sparse QP.  Arrays are read-only.
    """

    P: np.ndarray
    c: np.ndarray
    G: np.ndarray
    h_l: np.ndarray
    h_u: np.ndarray
    x_l: np.ndarray
    x_u: np.ndarray
    horizon: int
    n_u: int
    n_slack: int
    constant: float = 0.0
    state0: np.ndarray = field(default_factory=lambda: np.zeros(N_STATE))
    offset: np.ndarray | None = None

    @property
    def n(self) -> int:
        return self.n_u + self.n_slack

    def objective(self, z: np.ndarray) -> float:
        z = np.asarray(z, dtype=float)
        return float(0.5 * z @ self.P @ z + self.c @ z + self.constant)

    def plan_u(self, z: np.ndarray) -> np.ndarray:
        """``(N, 2)`` inputs of a solution ``z``."""
        return np.asarray(z, dtype=float)[: self.n_u].reshape(self.horizon, N_INPUT)

    def u0(self, z: np.ndarray) -> np.ndarray:
        return np.asarray(z, dtype=float)[:N_INPUT].copy()

    def slacks(self, z: np.ndarray) -> np.ndarray:
        """``(N, 4)`` slacks of a solution (``(N, 0)`` for the hard QP)."""
        per = self.n_slack // self.horizon
        return np.asarray(z, dtype=float)[self.n_u :].reshape(self.horizon, per)

    def violation(self, z: np.ndarray) -> float:
        """Largest violation of the constraints by ``z`` (0 when feasible)."""
        z = np.asarray(z, dtype=float)
        gz = self.G @ z
        parts = [gz - self.h_u, self.h_l - gz, z - self.x_u, self.x_l - z]
        return float(max(0.0, *(np.max(p) if p.size else 0.0 for p in parts)))


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class _Condensed:
    """Prediction matrices: ``s = Su u + Sx s0 + Sc c`` with ``s = (s_1..s_N)`` stacked."""

    su: np.ndarray  # (4N, 2N)
    sx: np.ndarray  # (4N, 4)
    sc: np.ndarray  # (4N, 4N)


@dataclass(frozen=True)
class PreparedModel:
    """A model's QP made by :meth:`MpcController.prepare_model`, ready to :meth:`install`."""

    a: np.ndarray  # (4, 4)
    b: np.ndarray  # (4, 2)
    solver: Any  # piqp.SparseSolver, set up (or refilled) with this model's equality matrix
    b_vec: np.ndarray  # the equality right-hand side (every solve rewrites it)
    owner: int  # id() of the controller that made it (the QP's sizes and weights are its own)
    c: np.ndarray | None = None  # the cost vector the solver was set up with (the goal's)


class MpcController:
    """Receding-horizon controller: :meth:`set_model` once per model, :meth:`solve` every step."""

    def __init__(
        self, settings: MpcSettings | None = None, *, area: AreaConfig | None = None
    ) -> None:
        self._settings = settings if settings is not None else MpcSettings()
        st = self._settings
        n = st.horizon
        sb = st.state_bound
        self.area = area if area is not None else AreaConfig((-sb[0], sb[0]), (-sb[1], sb[1]))
        self._n_var = n * _STAGE
        self._n_eq = n * N_STATE
        self._a: np.ndarray | None = None
        self._b: np.ndarray | None = None
        self._solver: piqp.SparseSolver | None = None
        # the solver the last install replaced, with the cost vector it has (prepare_model)
        self._spare: tuple[piqp.SparseSolver, np.ndarray | None] | None = None
        self._condensed: _Condensed | None = None
        self._prev_plan: np.ndarray | None = None
        self._last_state0: np.ndarray | None = None
        self._last_offset: np.ndarray | None = None
        self._last_reference: np.ndarray | None = None  # (N, 4) of the last solve, if any
        self._ub = np.array(st.input_bound)
        self._lb = -self._ub
        # The state box (4,) per component: positions from the area, velocities symmetric.
        self._box_hi = np.concatenate([self.area.upper_ne_m, np.array(sb[2:])])
        self._box_lo = np.concatenate([self.area.lower_ne_m, -np.array(sb[2:])])
        self._goal = np.zeros(N_STATE)
        # Vectors and matrices that do not depend on the model.
        self._p = self._hessian()
        self._c = np.zeros(self._n_var)
        self._c.reshape(n, _STAGE)[:, _SIG] = st.slack_linear_penalty
        self._g, self._h_l, self._h_u = self._soft_box_rows()
        x_l = np.full((n, _STAGE), -np.inf)
        x_u = np.full((n, _STAGE), np.inf)
        x_l[:, _U], x_u[:, _U] = -self._ub, self._ub
        x_l[:, _SIG] = 0.0
        self._x_l, self._x_u = x_l.ravel(), x_u.ravel()
        self._b_vec = np.zeros(self._n_eq)
        self._solver_c: np.ndarray | None = None  # the cost vector the solver has
        self._aeq_pattern = self._dynamics_pattern()  # the model only fills its values

    # ------------------------------------------------------------------ goal
    @property
    def goal_ne_m(self) -> np.ndarray:
        """``(2,)`` the (north, east) goal the cost is taken around."""
        return self._goal[:2].copy()

    def set_goal(self, goal_ne_m: tuple[float, float] | np.ndarray) -> None:
        """Track ``goal_ne_m`` ``(2,)`` (metres, local NED) from the next :meth:`solve` on.

        Only the QP's cost vector changes (``c_s = -2 Q s_ref`` on every stage); the matrices
        and the solver's factorisation stay.  A goal outside :attr:`area` raises
        :class:`~companion.nav.navigation.GoalOutsideArea`; a wrong shape ``ShapeError``.
        """
        goal = _checked("goal_ne_m", goal_ne_m, (2,))
        self.area.check_goal(goal)
        ref = goal_state(goal)
        if np.array_equal(ref, self._goal):
            return
        c = self._c.copy()  # a new array: a worker's prepare_model may be reading the old one
        c.reshape(self.settings.horizon, _STAGE)[:, _S] = (
            0.0 - 2.0 * np.array(self.settings.q_diag) * ref
        )
        self._goal = ref
        self._c = c

    # ------------------------------------------------------------------ model
    @property
    def settings(self) -> MpcSettings:
        """The (frozen) settings; fixed for the controller's life (they size the QP)."""
        return self._settings

    @property
    def has_model(self) -> bool:
        return self._solver is not None

    @property
    def model(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the current ``(A, B)``."""
        if self._a is None or self._b is None:
            raise MpcNotReady("no model: call set_model(a, b) first")
        return self._a.copy(), self._b.copy()

    def set_model(self, a: np.ndarray, b: np.ndarray) -> None:
        """(Re)build the QP for the model ``s' = A s + B u`` and set up a fresh PIQP solver.

        Raises ``ShapeError`` for shapes other than ``(4, 4)`` / ``(4, 2)`` or non-finite
        entries; the previous model stays in use then.
        """
        self.install(self.prepare_model(a, b))

    def prepare_model(self, a: np.ndarray, b: np.ndarray) -> PreparedModel:
        """Everything :meth:`set_model` builds, without touching the solver in use: the QP's
        equality matrix, and a PIQP solver holding it (the condensed form is built by
        :meth:`export_qp` when asked for: the loop never needs it).  It reads only what the
        constructor fixed, so an identification worker thread can prepare the next model while
        the control thread solves with the current one; :meth:`install` then swaps it in at the
        cost of a few assignments.

        The solvers are double-buffered: the one the last :meth:`install` replaced is the
        spare, and the next model only refills its equality matrix (``update(A=...)``, the
        pattern is the same for every model): 0.2 ms against 1.4 ms for a fresh solver's
        setup and first solve (``benchmarks/loop_parts.py``), all of it holding the GIL in
        the worker.  A fresh solver is set up when there is no spare (the first model, or two
        prepares before one install)."""
        a = _checked("a", a, (N_STATE, N_STATE))
        b = _checked("b", b, (N_STATE, N_INPUT))
        aeq = self._dynamics_matrix(a, b)
        spare, self._spare = self._spare, None  # taken, or None: one reader of it at a time
        if spare is not None:
            solver, c = spare
            solver.update(A=aeq)
            return PreparedModel(a, b, solver, np.zeros(self._n_eq), id(self), c)
        solver = piqp.SparseSolver()
        s = solver.settings
        st = self.settings
        s.verbose = False
        s.compute_timings = False
        s.max_iter = st.max_iter
        s.eps_abs = st.eps_abs
        s.eps_rel = st.eps_rel
        s.eps_duality_gap_abs = st.eps_duality_gap_abs
        s.eps_duality_gap_rel = st.eps_duality_gap_rel
        s.kkt_solver = piqp.KKTSolver.sparse_ldlt
        b_vec = np.zeros(self._n_eq)
        c = self._c  # read once: set_goal replaces the array, never writes into it
        solver.setup(
            self._p, c, aeq, b_vec, self._g, self._h_l, self._h_u,
            self._x_l, self._x_u,
        )  # fmt: skip
        solver.solve()  # the first solve of a fresh solver allocates: pay it here, off the step
        return PreparedModel(a, b, solver, b_vec, id(self), c)

    def install(self, prepared: PreparedModel) -> None:
        """Use a model made by this controller's :meth:`prepare_model`; the solver it replaces
        becomes the spare that the next :meth:`prepare_model` refills."""
        if prepared.owner != id(self):
            raise MpcNotReady("install: the prepared model belongs to another controller")
        if self._solver is not None and self._solver is not prepared.solver:
            self._spare = (self._solver, self._solver_c)
        self._a, self._b = prepared.a, prepared.b
        self._b_vec = prepared.b_vec
        self._solver = prepared.solver
        self._solver_c = prepared.c
        self._condensed = None  # export_qp builds it for this model when asked

    def reset(self) -> None:
        """Forget the previous plan (start of an episode); the model is kept."""
        self._prev_plan = None
        self._last_state0 = None
        self._last_offset = None
        self._last_reference = None

    # ------------------------------------------------------------------ solve
    def solve(
        self,
        state0: np.ndarray,
        *,
        offset: np.ndarray | None = None,
        max_iter: int | None = None,
        reference: np.ndarray | None = None,
    ) -> MpcResult:
        """Plan from ``state0`` ``(4,)`` with the optional affine term ``offset`` ``(N, 4)``.

        ``offset[k]`` is added to the prediction of step ``k -> k+1`` (``k = 0..N-1``).
        ``reference`` ``(N, 4)``, when given, is the reference state of stage ``k + 1`` for this
        solve only (a mission leg's, :func:`companion.nav.guidance.leg_reference`) in place of
        the goal's ``(goal, 0, 0)`` at every stage: only the cost vector changes (``c_s = -2 Q
        s_ref,k``), never the factorised matrices.  Without it the goal's cost vector is used,
        exactly as before.
        ``max_iter`` overrides ``settings.max_iter`` for this call only (e.g. a caller running
        late can shrink the budget).  Never raises for non-finite inputs (fallback instead);
        raises ``ShapeError`` for wrong shapes and :class:`MpcNotReady` before :meth:`set_model`.
        """
        t_start = time.perf_counter()
        if self._solver is None or self._a is None or self._b is None:
            raise MpcNotReady("no model: call set_model(a, b) first")
        iter_limit = self.settings.max_iter if max_iter is None else max_iter
        if isinstance(iter_limit, bool) or not isinstance(iter_limit, int | np.integer):
            raise ConfigError(f"max_iter must be a positive integer, got {max_iter!r}")
        if iter_limit < 1:
            raise ConfigError(f"max_iter must be a positive integer, got {max_iter!r}")
        n = self.settings.horizon
        s0 = _array("state0", state0, (N_STATE,))
        off = np.zeros((n, N_STATE)) if offset is None else _array("offset", offset, (n, N_STATE))
        self._last_state0 = self._last_offset = self._last_reference = None
        if not np.isfinite(s0).all():
            return self._fallback(
                FallbackReason.NONFINITE_STATE, NOT_RUN, 0, 0.0, None, None, t_start
            )
        if not np.isfinite(off).all():
            return self._fallback(
                FallbackReason.NONFINITE_OFFSET, NOT_RUN, 0, 0.0, None, None, t_start
            )
        ref = None if reference is None else _checked("reference", reference, (n, N_STATE))
        self._last_state0, self._last_offset = s0.copy(), off.copy()
        self._last_reference = ref
        b_vec = self._b_vec
        b_vec[:] = off.ravel()
        b_vec[:N_STATE] += self._a @ s0
        if b_vec.shape != (self._n_eq,):  # pragma: no cover - guarded by construction
            raise ShapeError(f"internal: b has shape {b_vec.shape}, expected ({self._n_eq},)")

        solver = self._solver
        if solver.settings.max_iter != iter_limit:
            solver.settings.max_iter = int(iter_limit)
        t0 = time.perf_counter()
        if ref is not None:  # a per-stage reference: its own cost vector, this solve only
            c = self._c.copy()
            c.reshape(n, _STAGE)[:, _S] = -2.0 * np.array(self.settings.q_diag) * ref
            solver.update(b=b_vec, c=c)
            self._solver_c = c
        elif self._solver_c is self._c:
            solver.update(b=b_vec)
        else:  # the goal changed (or a reference was used) since the solver last saw c
            solver.update(b=b_vec, c=self._c)
            self._solver_c = self._c
        status = solver.solve()
        elapsed = time.perf_counter() - t0
        status_name = status.name
        result = solver.result
        iters = int(result.info.iter)
        if status != piqp.PIQP_SOLVED:
            return self._fallback(_PIQP_REASONS.get(status_name, FallbackReason.UNSOLVED),
                                  status_name, iters, elapsed, s0, off, t_start)  # fmt: skip
        # ndarray methods, not the np.* wrappers: right after the solve every call runs with
        # cold caches, and this tail took about a fifth of the solve's own time
        # (docs/performance.md, "The lockstep loop on 2026-12-20")
        x = np.array(result.x, dtype=float).reshape(n, _STAGE)
        if not np.isfinite(x).all():
            return self._fallback(
                FallbackReason.NONFINITE_SOLUTION, status_name, iters, elapsed, s0, off, t_start
            )
        plan_u = x[:, _U]
        overshoot = float((np.abs(plan_u) - self._ub).max())
        if overshoot > self.settings.input_box_tolerance:
            return self._fallback(
                FallbackReason.INPUT_BOX_VIOLATION, status_name, iters, elapsed, s0, off, t_start
            )
        plan_u = plan_u.clip(self._lb, self._ub)  # a new array
        plan_s = np.empty((n + 1, N_STATE))
        plan_s[0], plan_s[1:] = s0, x[:, _S]
        max_slack = max(0.0, float(x[:, _SIG].max()))
        return self._finish(
            found=True, plan_u=plan_u, plan_s=plan_s, status=MpcStatus.SOLVED,
            solver_status=status_name, iterations=iters, solve_time_s=elapsed, reason=None,
            max_slack=max_slack, t_start=t_start,
        )  # fmt: skip

    def _fallback(
        self,
        reason: FallbackReason,
        solver_status: str,
        iterations: int,
        elapsed: float,
        s0: np.ndarray | None,
        off: np.ndarray | None,
        t_start: float,
    ) -> MpcResult:
        n = self.settings.horizon
        if self._prev_plan is None:
            plan_u = np.zeros((n, N_INPUT))
        else:
            plan_u = np.vstack([self._prev_plan[1:], self._prev_plan[-1:]])
        plan_u = plan_u.clip(self._lb, self._ub)
        if s0 is None or off is None:
            plan_s = np.full((n + 1, N_STATE), np.nan)
            max_slack = math.nan
        else:
            plan_s = self._rollout(s0, plan_u, off)
            excess = _box_excess(plan_s[1:], self._box_lo, self._box_hi)
            max_slack = max(0.0, float(np.max(excess))) if np.all(np.isfinite(excess)) else math.nan
        return self._finish(
            found=False, plan_u=plan_u, plan_s=plan_s, status=MpcStatus.FALLBACK,
            solver_status=solver_status, iterations=iterations, solve_time_s=elapsed,
            reason=reason, max_slack=max_slack, t_start=t_start,
        )  # fmt: skip

    def _finish(
        self,
        *,
        found: bool,
        plan_u: np.ndarray,
        plan_s: np.ndarray,
        status: MpcStatus,
        solver_status: str,
        iterations: int,
        solve_time_s: float,
        reason: FallbackReason | None,
        max_slack: float,
        t_start: float,
    ) -> MpcResult:
        # Last line of defence: the command is finite and inside the box, exactly.
        plan_u = plan_u.clip(self._lb, self._ub)
        if not np.isfinite(plan_u).all():  # pragma: no cover - plans are finite by construction
            raise AssertionError("MPC produced a non-finite plan")
        u0 = plan_u[0].copy()
        assert (np.abs(u0) <= self._ub).all(), "u0 outside the input box"
        self._prev_plan = plan_u.copy()
        for arr in (u0, plan_u, plan_s):
            arr.setflags(write=False)
        return MpcResult(
            found=found,
            u0=u0,
            plan_u=plan_u,
            plan_s=plan_s,
            status=status,
            solver_status=solver_status,
            iterations=iterations,
            solve_time_s=solve_time_s,
            fallback_reason=reason,
            deadline_missed=solve_time_s > self.settings.time_budget_s,
            max_slack=max_slack,
            total_time_s=time.perf_counter() - t_start,
        )

    def _rollout(self, s0: np.ndarray, plan_u: np.ndarray, off: np.ndarray) -> np.ndarray:
        assert self._a is not None and self._b is not None
        out = np.empty((plan_u.shape[0] + 1, N_STATE))
        out[0] = s0
        with np.errstate(over="ignore", invalid="ignore"):
            for k in range(plan_u.shape[0]):
                out[k + 1] = self._a @ out[k] + self._b @ plan_u[k] + off[k]
        return out

    # ------------------------------------------------------------------ export
    def export_qp(
        self,
        state0: np.ndarray | None = None,
        *,
        offset: np.ndarray | None = None,
        hard_state_box: bool = False,
        reference: np.ndarray | None = None,
    ) -> DenseQP:
        """The condensed QP for ``state0`` / ``offset`` / ``reference`` (default: those of the
        last solve; the goal's reference when that solve had none).

        With ``hard_state_box=True`` the slacks are dropped: that is eq. 15 of the paper (over
        ``u`` only; it may be infeasible).
        """
        if self._a is None or self._b is None:
            raise MpcNotReady("no model: call set_model(a, b) first")
        st = self.settings
        if self._condensed is None:  # only the baselines and benchmarks need it: not per model
            self._condensed = _condense(self._a, self._b, st.horizon)
        n = st.horizon
        if state0 is None:
            if self._last_state0 is None or self._last_offset is None:
                raise MpcNotReady("no state: pass state0 or call solve() first")
            s0, off = self._last_state0, self._last_offset
            if reference is None:
                reference = self._last_reference
        else:
            s0 = _checked("state0", state0, (N_STATE,))
            off = (np.zeros((n, N_STATE)) if offset is None
                   else _checked("offset", offset, (n, N_STATE)))  # fmt: skip
        cond = self._condensed
        qb = np.tile(st.q_diag, n)
        rb = np.tile(st.r_diag, n)
        free = cond.sx @ s0 + cond.sc @ off.ravel()  # predicted states with u = 0
        target = (np.tile(self._goal, n) if reference is None
                  else _checked("reference", reference, (n, N_STATE)).ravel())  # fmt: skip
        err = free - target  # their error from the reference
        n_u = n * N_INPUT
        n_sig = 0 if hard_state_box else n * N_STATE
        h_uu = 2.0 * (cond.su.T @ (qb[:, None] * cond.su)) + np.diag(2.0 * rb)
        p = np.zeros((n_u + n_sig, n_u + n_sig))
        p[:n_u, :n_u] = 0.5 * (h_uu + h_uu.T)
        c = np.zeros(n_u + n_sig)
        c[:n_u] = 2.0 * cond.su.T @ (qb * err)
        constant = float(err @ (qb * err))
        hi, lo = np.tile(self._box_hi, n), np.tile(self._box_lo, n)
        x_l = np.concatenate([-np.tile(st.input_bound, n), np.zeros(n_sig)])
        x_u = np.concatenate([np.tile(st.input_bound, n), np.full(n_sig, np.inf)])
        if hard_state_box:
            g = cond.su
            h_l, h_u = lo - free, hi - free
        else:
            p[n_u:, n_u:] = np.eye(n_sig) * 2.0 * st.slack_quadratic_penalty
            c[n_u:] = st.slack_linear_penalty
            eye = np.eye(n_sig)
            g = np.block([[cond.su, -eye], [-cond.su, -eye]])
            h_u = np.concatenate([hi - free, free - lo])
            h_l = np.full(2 * n_sig, -np.inf)
        return DenseQP(
            P=_readonly(p), c=_readonly(c), G=_readonly(g), h_l=_readonly(h_l),
            h_u=_readonly(h_u), x_l=_readonly(x_l), x_u=_readonly(x_u), horizon=n, n_u=n_u,
            n_slack=n_sig, constant=constant, state0=_readonly(s0), offset=_readonly(off),
        )  # fmt: skip

    # ------------------------------------------------------------------ building blocks
    def _hessian(self) -> sp.csc_matrix:
        import scipy.sparse as sp  # here: the config loader and the vehicle need no QP

        st = self.settings
        d = np.zeros((st.horizon, _STAGE))
        d[:, _U] = 2.0 * np.array(st.r_diag)
        d[:, _S] = 2.0 * np.array(st.q_diag)
        d[:, _SIG] = 2.0 * st.slack_quadratic_penalty
        idx = np.arange(self._n_var)
        # Explicit diagonal pattern even where Q has zeros: keeps the pattern model independent.
        return sp.csc_matrix((d.ravel(), (idx, idx)), shape=(self._n_var, self._n_var))

    def _soft_box_rows(self) -> tuple[sp.csc_matrix, np.ndarray, np.ndarray]:
        """Rows ``s - sigma <= b`` and ``-s - sigma <= b`` per step and state component."""
        import scipy.sparse as sp  # here: the config loader and the vehicle need no QP

        n = self.settings.horizon
        rows, cols, vals = [], [], []
        r = 0
        for k in range(n):
            base = k * _STAGE
            for i in range(N_STATE):
                for sign in (1.0, -1.0):
                    rows += [r, r]
                    cols += [base + _S.start + i, base + _SIG.start + i]
                    vals += [sign, -1.0]
                    r += 1
        g = sp.csc_matrix((vals, (rows, cols)), shape=(r, self._n_var))
        # per component: s_i - sigma_i <= hi_i, then -s_i - sigma_i <= -lo_i
        h_u = np.tile(np.column_stack([self._box_hi, -self._box_lo]).ravel(), n)
        return g, np.full(r, -np.inf), h_u

    def _dynamics_matrix(self, a: np.ndarray, b: np.ndarray) -> sp.csc_matrix:
        """``s_{k+1} - A s_k - B u_k = b_k`` (k = 0 has no ``s_0`` column: it is in ``b_0``).

        The pattern is the same for every model (explicit zeros kept), so it is built once
        (:meth:`_dynamics_pattern`) and each model only fills the values, in the pattern's
        order: the same matrix as a COO -> CSC conversion of the blocks, without its cost
        (0.9 ms a model here, in the identification worker, holding the GIL)."""
        import scipy.sparse as sp  # here: the config loader and the vehicle need no QP

        indices, indptr, order = self._aeq_pattern
        n = self.settings.horizon
        ones, mb, ma = np.ones(N_STATE), -b.ravel(), -a.ravel()
        vals = np.concatenate([ones, mb, *([ones, mb, ma] * (n - 1))])
        return sp.csc_matrix((vals[order], indices, indptr), shape=(self._n_eq, self._n_var))

    def _dynamics_pattern(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The CSC ``indices`` and ``indptr`` of the dynamics rows and, for each stored entry,
        its position in the block order of :meth:`_dynamics_matrix`'s values: per stage k the
        identity on ``s_{k+1}``, ``-B`` on ``u_k`` and (k > 0) ``-A`` on ``s_k``."""
        import scipy.sparse as sp

        n = self.settings.horizon
        rows, cols = [], []
        ii, jj = np.meshgrid(np.arange(N_STATE), np.arange(N_STATE), indexing="ij")
        iu, ju = np.meshgrid(np.arange(N_STATE), np.arange(N_INPUT), indexing="ij")
        for k in range(n):
            r0 = k * N_STATE
            base = k * _STAGE
            rows.append(r0 + np.arange(N_STATE))
            cols.append(base + _S.start + np.arange(N_STATE))
            rows.append((r0 + iu).ravel())
            cols.append((base + _U.start + ju).ravel())
            if k > 0:
                prev = (k - 1) * _STAGE + _S.start
                rows.append((r0 + ii).ravel())
                cols.append((prev + jj).ravel())
        r, c = np.concatenate(rows), np.concatenate(cols)
        # every entry is its own position + 1 (no entry is 0, none is summed: no duplicates)
        marker = sp.coo_matrix(
            (np.arange(1.0, r.size + 1.0), (r, c)), shape=(self._n_eq, self._n_var)
        ).tocsc()
        marker.sort_indices()
        order = marker.data.astype(np.int64) - 1
        return marker.indices.copy(), marker.indptr.copy(), order


def _box_excess(states: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``(k, 4)`` how far each state component is beyond the box ``[lo, hi]`` (negative
    inside)."""
    return np.maximum(states - hi, lo - states)


def _condense(a: np.ndarray, b: np.ndarray, n: int) -> _Condensed:
    """Eq. 10-12 plus the offset term: ``s_k = A^k s0 + sum_{j<k} A^{k-1-j} (B u_j + c_j)``."""
    powers = [np.eye(N_STATE)]
    for _ in range(n):
        powers.append(a @ powers[-1])
    powers_b = [p @ b for p in powers[:n]]  # A^i B depends on k - j only
    su = np.zeros((n * N_STATE, n * N_INPUT))
    sx = np.zeros((n * N_STATE, N_STATE))
    sc = np.zeros((n * N_STATE, n * N_STATE))
    for k in range(n):
        rk = slice(k * N_STATE, (k + 1) * N_STATE)
        sx[rk] = powers[k + 1]
        for j in range(k + 1):
            su[rk, j * N_INPUT : (j + 1) * N_INPUT] = powers_b[k - j]
            sc[rk, j * N_STATE : (j + 1) * N_STATE] = powers[k - j]
    return _Condensed(su=su, sx=sx, sc=sc)


def _array(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float array of exactly ``shape`` (``ShapeError`` otherwise); may be NaN."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name} must be a float array of shape {shape}") from exc
    if arr.shape != shape:
        raise ShapeError(f"{name} must have shape {shape}, got {arr.shape}")
    return arr


def _checked(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    """Like :func:`_array` and finite; returns a private copy."""
    arr = _array(name, value, shape)
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"{name} must be finite")
    return arr.copy()
