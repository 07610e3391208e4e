"""EM of many small RGB Gaussian mixtures at once (the appearance models of eq. (16)-(17)).

A frame refits about 16 part mixtures and one body mixture per person, each on at most
``AppearanceSettings.max_samples`` colours. scikit-learn's ``GaussianMixture.fit`` spends
most of its time per such fit in per-call overhead over tiny arrays, so the same algorithm
is written here for a batch of mixtures with the same number of components, padded to the
largest sample count (padding rows carry zero responsibility):

* initialisation as scikit-learn's ``init_params="k-means++"``: ``kmeans_plusplus`` with the
  fit's seed picks one sample per component, a one-hot responsibility there, one M-step; or,
  for a mixture given a start, that mixture's weights, means and covariances, the first
  E-step evaluated with them (scikit-learn's ``weights_init``, ``means_init`` and
  ``precisions_init``);
* EM steps as scikit-learn's (full covariances, ``reg_covar`` = ``min_variance`` added to
  every diagonal, n_k + 10 eps), each mixture stopping when its mean log-likelihood changes
  by less than ``EM_TOLERANCE`` or after ``em_iterations`` steps.

The fitted parameters agree with scikit-learn's to rounding (~1e-9 relative, the order of
floating-point sums differs), except where rounding moves a fit across its stopping test.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: Stop when the mean log-likelihood per sample changes by less than this, nats
#: (scikit-learn's default ``tol``).
EM_TOLERANCE = 1e-3
#: log(2 pi): the normaliser of a Gaussian per dimension.
_LOG_2PI = np.log(2.0 * np.pi)
#: scikit-learn adds this to every component's responsibility sum n_k.
_NK_EPS = 10.0 * np.finfo(np.float64).eps


def _precision_cholesky(cov: np.ndarray) -> np.ndarray:
    """(..., 3, 3) upper-triangular P with P P^T = cov^-1 (scikit-learn's
    ``precisions_cholesky_``: the transposed inverse of cov's lower Cholesky factor)."""
    return np.swapaxes(np.linalg.inv(np.linalg.cholesky(cov)), -1, -2)


def _m_step(X, resp, reg_covar):
    """n_k (B, K), means (B, K, 3), covariances (B, K, 3, 3) from responsibilities
    (B, N, K) (zero on padding rows) of colours X (B, N, 3). Batched matrix products, one
    component at a time (einsum over four axes is several times slower here)."""
    nk = resp.sum(axis=1) + _NK_EPS  # (B, K)
    means = np.matmul(np.swapaxes(resp, 1, 2), X) / nk[..., None]
    cov = np.empty(means.shape + (3,))
    for k in range(means.shape[1]):
        diff = X - means[:, k, None]  # (B, N, 3)
        cov[:, k] = np.matmul(np.swapaxes(resp[:, :, k, None] * diff, 1, 2), diff)
    cov /= nk[..., None, None]
    cov += reg_covar * np.eye(3)
    return nk, means, cov


def _e_step(X, mask, counts, weights, means, prec_chol):
    """(mean log-likelihood per mixture (B,), responsibilities (B, N, K))."""
    B, N = mask.shape
    K = means.shape[1]
    log_det = np.log(np.diagonal(prec_chol, axis1=-2, axis2=-1)).sum(axis=-1)  # (B, K)
    weighted = np.empty((B, N, K))
    for k in range(K):
        y = np.matmul(X, prec_chol[:, k]) - np.matmul(means[:, k, None], prec_chol[:, k])
        weighted[:, :, k] = -0.5 * (3 * _LOG_2PI + (y * y).sum(axis=-1))
    weighted += (log_det + np.log(weights))[:, None]
    top = weighted.max(axis=-1, keepdims=True)
    norm = np.log(np.exp(weighted - top).sum(axis=-1)) + top[..., 0]  # (B, N)
    resp = np.exp(weighted - norm[..., None]) * mask[..., None]
    return (norm * mask).sum(axis=1) / counts, resp


def fit_mixtures(
    pools: Sequence[np.ndarray],
    components: int,
    seeds: Sequence[int],
    reg_covar: float,
    max_iter: int,
    starts: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray] | None] | None = None,
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Fit one ``components``-Gaussian mixture to each pool of colours (module doc).

    pools: per mixture (N_b, 3) float64 colours, grey levels, N_b >= components.
    seeds: per mixture the k-means++ seed. reg_covar: added to covariance diagonals,
    grey levels^2. max_iter: EM steps at most. starts: per mixture None (k-means++) or the
    (weights (K,), means (K, 3), covariances (K, 3, 3)) EM starts from.
    Returns per mixture (weights (K,), means (K, 3), covariances (K, 3, 3)).
    """
    from sklearn.cluster import kmeans_plusplus  # the fitting processes only

    if not pools:
        return []
    n_max = max(p.shape[0] for p in pools)
    B, K = len(pools), int(components)
    X = np.zeros((B, n_max, 3))
    mask = np.zeros((B, n_max))
    resp = np.zeros((B, n_max, K))
    starts = [None] * B if starts is None else list(starts)
    if len(starts) != B:
        raise ValueError(f"{B} pools but {len(starts)} starts")
    for b, (pool, seed) in enumerate(zip(pools, seeds, strict=True)):
        X[b, : pool.shape[0]] = pool
        mask[b, : pool.shape[0]] = 1.0
        if starts[b] is None:  # a started mixture keeps zero responsibilities: its start
            _, index = kmeans_plusplus(pool, K, random_state=int(seed))  # replaces the M-step
            resp[b, index, np.arange(K)] = 1.0
    counts = mask.sum(axis=1)
    nk, means, cov = _m_step(X, resp, reg_covar)
    weights = nk / counts[:, None]  # scikit-learn's _initialize divides by n, not sum n_k
    for b, start in enumerate(starts):
        if start is not None:
            w, mu, sigma = (np.asarray(a, dtype=np.float64) for a in start)
            if w.shape != (K,) or mu.shape != (K, 3) or sigma.shape != (K, 3, 3):
                raise ValueError(f"start {b}: not a {K}-component RGB mixture")
            weights[b], means[b], cov[b] = w, mu, sigma
    prec = _precision_cholesky(cov)
    lower = np.full(B, -np.inf)
    active = np.ones(B, dtype=bool)
    for _ in range(int(max_iter)):
        a = np.flatnonzero(active)
        ll, r = _e_step(X[a], mask[a], counts[a], weights[a], means[a], prec[a])
        nk_a, means[a], cov[a] = _m_step(X[a], r, reg_covar)
        weights[a] = nk_a / nk_a.sum(axis=1, keepdims=True)
        prec[a] = _precision_cholesky(cov[a])
        change = ll - lower[a]
        lower[a] = ll
        active[a[np.abs(change) < EM_TOLERANCE]] = False
        if not active.any():
            break
    return [(weights[b], means[b], cov[b]) for b in range(B)]
