"""Transition-model identification: the sample window and least squares (eq. 17-21).

Given M samples ``(s_n, u_n, s_{n+1})`` stacked as ``state (M, 4)``, ``control (M, 2)``,
``next_state (M, 4)`` and an optional known disturbance ``disturbance_state (M, 4)`` (state
units, eq. 33), :func:`least_squares_ab` solves

    min_{A, B} sum_n || A s_n + B u_n - (s_{n+1} - d_n) ||^2         (eq. 19, or 21 with d)

row by row (the problem is separable), then sets entries with ``|value| < zero_threshold`` to 0
(paper Section 4.1.4).  A window that is too short or too badly conditioned is rejected with a
reason (the Pilot then keeps its previous model): an ill-posed fit is a result, not an exception.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.errors import ShapeError
from companion.nav.model import N_INPUT, N_STATE

__all__ = ["LeastSquaresResult", "least_squares_ab", "SampleWindow"]


@dataclass(frozen=True)
class LeastSquaresResult:
    """Outcome of one least-squares fit. ``a`` ``(4, 4)`` and ``b`` ``(4, 2)`` when found."""

    found: bool
    a: np.ndarray | None
    b: np.ndarray | None
    n_samples: int
    condition: float
    reason: str
    #: Largest standard error of an entry of [Â B̂] (residual std times sqrt((X^T X)^-1)_jj):
    #: how well the window pins the model down, in the entries' own units.
    max_standard_error: float = float("inf")


def least_squares_ab(
    state: np.ndarray,
    control: np.ndarray,
    next_state: np.ndarray,
    *,
    disturbance_state: np.ndarray | None = None,
    zero_threshold: float = 0.01,
    max_condition: float = 1e8,
    ridge: float = 0.0,
    max_standard_error: float = float("inf"),
) -> LeastSquaresResult:
    """Least-squares Â, B̂ (eq. 19; eq. 21 when ``disturbance_state`` is given).

    ``ridge`` > 0 adds ``ridge * I`` to the normal matrix (the authors' fallback); the
    conditioning check uses the normal matrix actually solved.  A fit whose largest standard
    error exceeds ``max_standard_error`` is refused: with observation noise a short window gives
    a well-conditioned but badly biased model, and conditioning alone does not see it.
    """
    s = np.asarray(state, dtype=float)
    u = np.asarray(control, dtype=float)
    s_next = np.asarray(next_state, dtype=float)
    m = s.shape[0] if s.ndim == 2 else -1
    if s.shape != (m, N_STATE) or u.shape != (m, N_INPUT) or s_next.shape != (m, N_STATE):
        raise ShapeError(
            "least_squares_ab: expected state (M, 4), control (M, 2), next_state (M, 4); got "
            f"{s.shape}, {u.shape}, {s_next.shape}"
        )
    target = s_next
    if disturbance_state is not None:
        d = np.asarray(disturbance_state, dtype=float)
        if d.shape != (m, N_STATE):
            raise ShapeError(f"least_squares_ab: disturbance_state must be ({m}, 4), got {d.shape}")
        target = s_next - d
    n_reg = N_STATE + N_INPUT
    if m < n_reg:
        return LeastSquaresResult(
            False, None, None, m, float("inf"), f"only {m} samples (< {n_reg})"
        )
    regressors = np.hstack([s, u])  # (M, 6)
    if not (np.all(np.isfinite(regressors)) and np.all(np.isfinite(target))):
        return LeastSquaresResult(False, None, None, m, float("inf"), "non-finite samples")
    normal = regressors.T @ regressors
    if ridge > 0:
        normal = normal + ridge * np.eye(n_reg)
    condition = float(np.linalg.cond(normal))
    if not condition < max_condition:
        return LeastSquaresResult(
            False,
            None,
            None,
            m,
            condition,
            f"ill-conditioned (cond {condition:.3g} >= {max_condition:.3g})",
        )
    theta = np.linalg.solve(normal, regressors.T @ target)  # (6, 4): column i = [a_i; b_i]
    dof = m - n_reg
    if dof > 0:
        rss = np.sum((target - regressors @ theta) ** 2, axis=0)  # (4,) per state row
        inv_diag = np.diag(np.linalg.inv(normal))  # (6,)
        max_se = float(np.sqrt(np.max(rss) / dof * np.max(inv_diag)))
    else:
        max_se = float("inf")
    if not max_se <= max_standard_error:
        return LeastSquaresResult(
            False, None, None, m, condition,
            f"uncertain (max standard error {max_se:.3g} > {max_standard_error:.3g})",
            max_se,
        )  # fmt: skip
    theta[np.abs(theta) < zero_threshold] = 0.0
    a_hat = np.ascontiguousarray(theta[:N_STATE].T)
    b_hat = np.ascontiguousarray(theta[N_STATE:].T)
    return LeastSquaresResult(True, a_hat, b_hat, m, condition, "ok", max_se)


class SampleWindow:
    """Ring buffer of the last ``capacity`` samples ``(s_n, u_n, s_{n+1})``, oldest first, each
    with what the vehicle reported of step n when it does (NaN otherwise): its thrusters' body
    force over the step ``(2,)`` N and its heading at s_n, rad (:mod:`companion.nav.thrust`)."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ShapeError(f"SampleWindow: capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._s = np.zeros((capacity, N_STATE))
        self._u = np.zeros((capacity, N_INPUT))
        self._s_next = np.zeros((capacity, N_STATE))
        self._force = np.full((capacity, 2), np.nan)
        self._heading = np.full(capacity, np.nan)
        self._count = 0  # total appended
        self._head = 0  # next write index

    def __len__(self) -> int:
        return min(self._count, self.capacity)

    def append(
        self,
        state: np.ndarray,
        control: np.ndarray,
        next_state: np.ndarray,
        force_body_n: np.ndarray | None = None,
        heading_rad: float | None = None,
    ) -> None:
        self._s[self._head] = state
        self._u[self._head] = control
        self._s_next[self._head] = next_state
        self._force[self._head] = np.nan if force_body_n is None else force_body_n
        self._heading[self._head] = np.nan if heading_rad is None else heading_rad
        self._head = (self._head + 1) % self.capacity
        self._count += 1

    def _index(self, last: int | None) -> np.ndarray:
        n = len(self)
        if last is not None:
            n = min(n, last)
        return (self._head - n + np.arange(n)) % self.capacity

    def arrays(self, last: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies ``(state (M,4), control (M,2), next_state (M,4))``, oldest first."""
        idx = self._index(last)
        return self._s[idx], self._u[idx], self._s_next[idx]

    def vehicle_arrays(self, last: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Copies ``(force_body_n (M,2), heading_rad (M,))`` of the same samples (NaN where the
        vehicle reported nothing)."""
        idx = self._index(last)
        return self._force[idx], self._heading[idx]
