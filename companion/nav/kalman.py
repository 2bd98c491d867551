"""Linear Kalman filter: predict/update as pure functions plus a thin stateful class.

Shapes: state ``x (n,)``, covariance ``p (n, n)``, transition ``a (n, n)``, input matrix
``b (n, m)``, control ``u (m,)``, process noise ``q (n, n)``, observation ``z (k,)``,
observation matrix ``h (k, n)``, observation noise ``r (k, k)``.

The update uses the Joseph form and re-symmetrises, so the covariance stays symmetric positive
semi-definite in floating point (a property test checks it).
"""

from __future__ import annotations

import numpy as np

from companion.errors import ShapeError

__all__ = ["kf_predict", "kf_update", "kf_update_direct", "KalmanFilter"]


def kf_predict(
    x: np.ndarray,
    p: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    u: np.ndarray,
    q: np.ndarray,
    offset: np.ndarray | None = None,
    covariance_a: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Prior ``x' = a x + b u (+ offset)``, ``p' = F p F^T + q`` with ``F = a``, or
    ``F = covariance_a (n, n)`` when given (the authors' code propagates P with the true A
    while the state follows the estimated one)."""
    x_next = a @ x + b @ u
    if offset is not None:
        x_next = x_next + offset
    f = a if covariance_a is None else covariance_a
    p_next = f @ p @ f.T + q
    return x_next, 0.5 * (p_next + p_next.T)


def kf_update(
    x: np.ndarray, p: np.ndarray, z: np.ndarray, h: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Posterior after observing ``z = h x + noise(r)`` (Joseph form)."""
    innovation = z - h @ x
    s = h @ p @ h.T + r
    gain = np.linalg.solve(s, h @ p).T  # p h^T s^-1, s symmetric
    x_post = x + gain @ innovation
    i_kh = np.eye(p.shape[0]) - gain @ h
    p_post = i_kh @ p @ i_kh.T + gain @ r @ gain.T
    return x_post, 0.5 * (p_post + p_post.T)


def kf_update_direct(
    x: np.ndarray, p: np.ndarray, z: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`kf_update` with ``h = I`` (the whole state observed), without the products by
    ``h``: ``K = P S^-1`` with ``S = P + R``, then the same Joseph form.  Equal to
    ``kf_update(x, p, z, np.eye(n), r)`` up to rounding (a unit test checks it), with about
    half the matrix products."""
    s = p + r
    gain = np.linalg.solve(s, p).T  # p s^-1: p and s are symmetric
    x_post = x + gain @ (z - x)
    i_k = -gain
    i_k.flat[:: i_k.shape[0] + 1] += 1.0  # I - K
    p_post = i_k @ p @ i_k.T + gain @ r @ gain.T
    return x_post, 0.5 * (p_post + p_post.T)


class KalmanFilter:
    """Stateful wrapper over :func:`kf_predict` / :func:`kf_update_direct` (H = I)."""

    def __init__(self, *, q: np.ndarray, r: np.ndarray, p0: np.ndarray) -> None:
        self.q = np.array(q, dtype=float)
        self.r = np.array(r, dtype=float)
        self.p0 = np.array(p0, dtype=float)
        n = self.p0.shape[0]
        for name, m in (("q", self.q), ("r", self.r), ("p0", self.p0)):
            if m.shape != (n, n):
                raise ShapeError(f"KalmanFilter: {name} must have shape ({n}, {n}), got {m.shape}")
        self.x: np.ndarray | None = None
        self.p = self.p0.copy()
        #: A fixed ``(n, n)`` transition for the covariance prediction instead of the model's
        #: (:func:`kf_predict`).  Only a simulator that knows the true A sets it (simbridge's
        #: ``kf_covariance: true_a``); the companion's configuration cannot.
        self.covariance_a: np.ndarray | None = None

    @property
    def initialised(self) -> bool:
        return self.x is not None

    def reset(self, z: np.ndarray) -> np.ndarray:
        """Start from an observation: x = z, P = P0."""
        self.x = np.array(z, dtype=float)
        self.p = self.p0.copy()
        return self.x

    def step(
        self,
        z: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        u: np.ndarray,
        offset: np.ndarray | None = None,
    ) -> np.ndarray:
        """Predict with the model and the previous control, then update with ``z``."""
        if self.x is None:
            return self.reset(z)
        x_prior, p_prior = kf_predict(
            self.x, self.p, a, b, u, self.q, offset, covariance_a=self.covariance_a
        )
        self.x, self.p = kf_update_direct(x_prior, p_prior, z, self.r)
        if not (np.isfinite(self.x).all() and np.isfinite(self.p).all()):
            # A diverged estimate is worth less than the raw observation: restart from it.
            return self.reset(z)
        return self.x
