"""The weighted fit of ``(X, Y)`` and of the noise levels: Levenberg-Marquardt on the 12
unknowns, variance components by Forstner's (Helmert, REML) iteration, the least-trimmed
robust start of the outlier tests, their leave-one-out statistics and threshold, and the
covariance averaged over the noise levels the data allow."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.discrepancy import Pose, Problem, transposed
from calibration.handeye import MIN_SAMPLES
from harvest_core.transforms import Transform


def _whiteners(S: np.ndarray) -> np.ndarray:
    """(n, 6, 6) covariances -> L^-1 with S = L L^T."""
    return np.linalg.inv(np.linalg.cholesky(S))


def _fit(prob: Problem, X0, Y0, S: np.ndarray, iterations: int = 30, start: tuple | None = None):
    """Minimise ``sum_i e_i^T S_i^-1 e_i`` by Levenberg-Marquardt on the 12 unknowns.

    Returns ``(X, Y, cost, e, J)`` with the discrepancies and their Jacobian at the result;
    ``start``: ``(e, J)`` already known at ``(X0, Y0)``."""
    Li = _whiteners(S)
    X, Y = X0, Y0

    def whitened(e):
        return np.einsum("nij,nj->ni", Li, e).ravel()

    e, J = start if start is not None else prob.e_and_jacobian(X, Y)
    r = whitened(e)
    cost = 0.5 * float(r @ r)
    mu = 1e-6
    for _ in range(iterations):
        Jw = np.einsum("nij,njk->nik", Li, J).reshape(-1, 12)
        g = Jw.T @ r
        N = Jw.T @ Jw
        scale = np.sqrt(np.maximum(np.diag(N), 1e-300))
        accepted = False
        for _try in range(12):
            A = N / np.outer(scale, scale) + mu * np.eye(12)
            step = -np.linalg.solve(A, g / scale) / scale
            RX, tX, RY, tY = Problem.unpack(X, Y, step)
            Xn, Yn = Pose(RX[0], tX[0]), Pose(RY[0], tY[0])
            en, Jn = prob.e_and_jacobian(Xn, Yn)  # as cheap as e alone (one batched call)
            rn = whitened(en)
            cn = 0.5 * float(rn @ rn)
            if cn <= cost:
                accepted = True
                break
            mu *= 10
        if not accepted:
            break
        small = cost - cn <= 1e-10 * max(cost, 1e-300) or np.max(np.abs(step)) < 1e-12
        X, Y, r, cost, e, J = Xn, Yn, rn, cn, en, Jn
        mu = max(mu / 10, 1e-9)
        if small:
            break
    return X, Y, cost, e, J


@dataclass
class FitState:
    """A fit at fixed noise levels ``theta`` and its analysis: covariances, discrepancies, their
    Jacobian, the parameter covariance ``C``, the leave-one-out statistics ``T``, the redundancy
    shares and the variance factor."""

    X: Transform
    Y: Transform
    theta: np.ndarray
    comps: list
    S: np.ndarray
    e: np.ndarray
    J: np.ndarray
    C: np.ndarray
    Qv: np.ndarray
    T: np.ndarray
    red: np.ndarray
    variance_factor: float


def _analyse(prob: Problem, X, Y, theta: np.ndarray, comps, eJ: tuple | None = None) -> FitState:
    S = sum(th * c for th, c in zip(theta, comps))
    e, J = eJ if eJ is not None else prob.e_and_jacobian(X, Y)
    W = np.linalg.inv(S)
    N = np.einsum("nji,njk,nkl->il", J, W, J)
    C = np.linalg.pinv(N)
    Qv = S - J @ C @ transposed(J)
    Qv = (Qv + transposed(Qv)) / 2
    # leave-one-out statistic of each sample; pinv guards blocks the others do not check at all
    T = np.einsum("ni,nij,nj->n", e, np.linalg.pinv(Qv, hermitian=True, rcond=1e-10), e)
    # redundancy share of every component: tr(W theta_k Q_k W Qv), summed over samples
    red = np.array([float(np.einsum("nij,njk,nkl,nli->", W, th * c, W, Qv)) for th, c in zip(theta, comps)])
    r = max(6 * prob.n - 12, 1)
    vf = float(np.einsum("ni,nij,nj->", e, W, e)) / r
    return FitState(X, Y, theta, comps, S, e, J, C, Qv, T, red, vf)


def outlier_threshold(alpha: float, redundancy: float) -> float:
    """``6 F(6, r; 1 - alpha)``: the chi-square(6) quantile with the noise estimated on ``r`` degrees of freedom."""
    from scipy.special import fdtri

    return float(6 * fdtri(6, max(redundancy, 1.0), 1 - alpha))


def _block_diag(B: np.ndarray) -> np.ndarray:
    n = len(B)
    out = np.zeros((6 * n, 6 * n))
    for i in range(n):
        out[6 * i:6 * i + 6, 6 * i:6 * i + 6] = B[i]
    return out


def _helmert(st: FitState, comps, theta: np.ndarray, keep: np.ndarray, estimate_mask: np.ndarray,
             lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """One Fisher-scoring (Helmert, REML) update of the variance components from the samples in
    ``keep``. A component the update would take out of its bounds is held at the bound and the
    others are solved again without it (an active set), so a bound never biases the rest."""
    idx = np.flatnonzero(keep)
    W = _block_diag(np.linalg.inv(st.S[idx]))
    J = st.J[idx].reshape(-1, 12)
    C = np.linalg.pinv(J.T @ W @ J)
    WJ = W @ J
    P = W - WJ @ C @ WJ.T
    v = st.e[idx].ravel()
    Pv = P @ v
    m = len(idx)
    Pr = P.reshape(6 * m, m, 6)
    PQ = [np.einsum("anj,njk->ank", Pr, c[idx]).reshape(6 * m, 6 * m) for c in comps]
    k = len(comps)
    H = np.array([[float(np.sum(PQ[a] * PQ[b].T)) for b in range(k)] for a in range(k)])
    Pvb = Pv.reshape(m, 6)
    q = np.array([float(np.einsum("ni,nij,nj->", Pvb, c[idx], Pvb)) for c in comps])
    new = theta.copy()
    free = list(np.flatnonzero(estimate_mask))
    while free:
        fixed = [j for j in range(k) if j not in free]
        rhs = q[free] - H[np.ix_(free, fixed)] @ new[fixed]
        sol = np.linalg.lstsq(H[np.ix_(free, free)], rhs, rcond=None)[0]
        out = [j for j, x in zip(free, sol) if not lo[j] <= x <= hi[j]]
        for j, x in zip(free, sol):
            new[j] = x
        if not out:
            break
        for j in out:
            new[j] = lo[j] if new[j] < lo[j] else hi[j]
            free.remove(j)
    return new


def vce(prob: Problem, X, Y, theta, bounds, estimate_mask, comps, iterations: int = 30, tol: float = 1e-3) -> FitState:
    """Alternate fits of ``(X, Y)`` and variance-component updates (Fisher scoring) until the
    noise levels change by less than ``tol`` (relative)."""
    theta = np.asarray(theta, float).copy()
    lo, hi = np.asarray(bounds, float).T
    eJ = None
    for it in range(iterations):
        S = sum(th * c for th, c in zip(theta, comps))
        X, Y, _cost, *eJ = _fit(prob, X, Y, S, iterations=30 if it == 0 else 5, start=eJ)
        if not np.any(estimate_mask):
            break
        st = _analyse(prob, X, Y, theta, comps, eJ)
        new = np.clip(_helmert(st, comps, theta, np.ones(prob.n, bool), estimate_mask, lo, hi), lo, hi)
        change = float(np.max(np.abs(np.log(new / theta))))
        theta = new
        if change < tol:
            break
    S = sum(th * c for th, c in zip(theta, comps))
    X, Y, _cost, *eJ = _fit(prob, X, Y, S, start=eJ)
    return _analyse(prob, X, Y, theta, comps, eJ)


def _statistics(prob: Problem, X, Y, theta, fit: np.ndarray) -> np.ndarray:
    """Every sample's test statistic for a solution fitted on the samples in ``fit``: the
    leave-one-out ``e^T (S - J C J^T)^-1 e`` for those, ``e^T (S + J C J^T)^-1 e`` for the others."""
    comps = prob.components(X, Y)
    S = sum(th * c for th, c in zip(theta, comps))
    e, J = prob.e_and_jacobian(X, Y)
    W = np.linalg.inv(S[fit])
    C = np.linalg.pinv(np.einsum("nji,njk,nkl->il", J[fit], W, J[fit]))
    JCJ = J @ C @ transposed(J)
    Q = np.where(fit[:, None, None], S - JCJ, S + JCJ)
    return np.einsum("ni,nij,nj->n", e, np.linalg.pinv((Q + transposed(Q)) / 2, hermitian=True, rcond=1e-10), e)


def trimmed_start(prob: Problem, st: FitState, bounds, estimate, max_fraction: float, steps: int = 6) -> FitState:
    """A robust start for the outlier tests: the noise levels from the ``h = (1 - max_fraction) n``
    samples that agree best (concentration steps of a least-trimmed fit), corrected for the
    trimming (chi-square with 6 degrees of freedom truncated at its ``h/n`` quantile)."""
    from scipy.special import chdtr, chdtri

    n = prob.n
    h = max(MIN_SAMPLES + 2, int(np.ceil((1 - max_fraction) * n)))
    if h >= n or not np.any(estimate):
        return st
    q = chdtri(6, 1 - h / n)
    shrink = chdtr(8, q) / chdtr(6, q)  # E[T | T <= q] / 6 under the model
    lo, hi = np.asarray(bounds, float).T
    X, Y, theta = st.X, st.Y, st.theta
    T = st.T
    keep = None
    for _ in range(steps):
        new_keep = np.sort(np.argsort(T)[:h])
        if keep is not None and np.array_equal(new_keep, keep):
            break
        keep = new_keep
        sub = prob.subset(keep)
        sk = vce(sub, X, Y, theta, bounds, estimate, sub.components(X, Y))
        X, Y = sk.X, sk.Y
        theta = np.where(estimate, np.clip(sk.theta / shrink, lo, hi), sk.theta)
        fit = np.zeros(n, bool)
        fit[keep] = True
        T = _statistics(prob, X, Y, theta, fit)
    comps = prob.components(X, Y)
    return _analyse(prob, X, Y, theta, comps)


def noise_uncertain_cov(prob: Problem, st: FitState, estimate: np.ndarray, bounds) -> tuple[np.ndarray, np.ndarray]:
    """The covariance of ``(X, Y)`` averaged over the noise levels the data allow: their REML
    covariance ``2 H^-1`` (inverse Fisher information; large when two noise sources look alike in
    the data) in log space, spread by sigma points (the unscented transform). A noise level held
    at a bound counts as known. Returns (covariance, per-level standard deviation of log theta)."""
    lo, hi = np.asarray(bounds, float).T
    free = [k for k in range(len(st.theta)) if estimate[k] and not (np.isclose(st.theta[k], lo[k], rtol=1e-6)
                                                                       or np.isclose(st.theta[k], hi[k], rtol=1e-6))]
    sd_log = np.zeros(len(st.theta))
    if not free:
        return st.C, sd_log
    n = prob.n
    W = _block_diag(np.linalg.inv(st.S))
    J = st.J.reshape(-1, 12)
    WJ = W @ J
    P = W - WJ @ np.linalg.pinv(J.T @ WJ) @ WJ.T
    Pr = P.reshape(6 * n, n, 6)
    PQ = [np.einsum("anj,njk->ank", Pr, st.comps[k]).reshape(6 * n, 6 * n) for k in free]
    H = np.array([[float(np.sum(a * b.T)) for b in PQ] for a in PQ])
    th = st.theta[free]
    cov_log = 2.0 * np.linalg.pinv(H) / np.outer(th, th)
    cov_log = (cov_log + cov_log.T) / 2
    d = np.sqrt(np.clip(np.diag(cov_log), 0, 4.0))  # at most a factor e^2 either way per sigma
    corr = cov_log / np.outer(np.maximum(np.sqrt(np.diag(cov_log)), 1e-300), np.maximum(np.sqrt(np.diag(cov_log)),
                                                                                          1e-300))
    cov_log = np.outer(d, d) * np.clip(corr, -1, 1)
    sd_log[free] = d
    k = len(free)
    w0 = 1.0 / 3.0
    L = np.linalg.cholesky(cov_log + np.eye(k) * 1e-12) * np.sqrt(k / (1 - w0))
    C_mean = w0 * st.C
    for sign in (1.0, -1.0):
        for j in range(k):
            theta = st.theta.copy()
            theta[free] = th * np.exp(sign * L[:, j])
            S = sum(t * c for t, c in zip(theta, st.comps))
            C_mean = C_mean + (1 - w0) / (2 * k) * np.linalg.pinv(
                np.einsum("nji,njk,nkl->il", st.J, np.linalg.inv(S), st.J))
    return C_mean, sd_log
