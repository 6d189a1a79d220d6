"""Exact t-SNE in torch (van der Maaten & Hinton, 2008), for the paper's Fig. 1 feature plots.

No scikit-learn: this is the textbook exact algorithm, ``O(N^2)`` memory and time per
iteration, fine for up to a few thousand points (2,000 points x 1,000 iterations take tens of
seconds on one CPU thread).

1. **Affinities.** Squared Euclidean distances ``d_ij`` of the inputs (float64). For each
   point a precision ``beta_i`` is found by bisection (doubling it while no upper bound is known) so that
   the conditional distribution ``p_j|i ∝ exp(-beta_i d_ij)`` (``p_i|i = 0``) has the requested
   perplexity: its Shannon entropy equals ``log(perplexity)`` (natural log) to ``tol``. The
   joint affinities are ``P = (P_cond + P_cond^T) / (2N)``. A perplexity above ``(N - 1) / 3``
   is lowered to it (too few neighbours to calibrate against).
2. **Embedding.** Student-t similarities ``q_ij ∝ (1 + |y_i - y_j|^2)^-1`` in 2-D; gradient
   ``dC/dy_i = 4 Σ_j (p_ij - q_ij)(y_i - y_j)(1 + |y_i - y_j|^2)^-1``.
3. **Optimisation.** Gradient descent with momentum (0.5 for the early-exaggeration phase,
   then 0.8) and per-coordinate adaptive gains (+0.2 when the gradient changes sign, x0.8
   otherwise, floor 0.01), the original paper's scheme. Early exaggeration multiplies ``P``
   by 12 for the first 250 iterations. The learning rate defaults to
   ``max(N / early_exaggeration / 4, 50)`` (Belkina et al., 2019). The embedding is
   re-centred every step.
4. **Initialisation and seeding.** ``init="pca"`` (default): the first two principal
   components of the centred inputs, scaled so the first has standard deviation 1e-4
   (deterministic; PCA signs are fixed so the largest-magnitude entry of each component is
   positive). ``init="random"``: ``N(0, 1e-4^2)`` from a ``torch.Generator`` seeded with
   ``seed``. With a given ``init``/``seed`` and the same torch thread count, results are
   reproducible bit for bit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

__all__ = ["TSNEResult", "tsne", "conditional_probabilities", "joint_probabilities", "squared_distances"]


@dataclass
class TSNEResult:
    """The embedding ``[N, 2]`` with what produced it."""

    embedding: torch.Tensor
    kl_divergence: float
    perplexity: float
    n_iter: int
    learning_rate: float


def squared_distances(x: torch.Tensor) -> torch.Tensor:
    """``[N, N]`` squared Euclidean distances (clamped at 0, exact zeros on the diagonal)."""
    sq = (x * x).sum(1)
    d = (sq[:, None] + sq[None, :] - 2.0 * x @ x.T).clamp_min_(0.0)
    d.fill_diagonal_(0.0)
    return d


def conditional_probabilities(dist2: torch.Tensor, perplexity: float, tol: float = 1e-5,
                              max_iter: int = 200) -> tuple[torch.Tensor, torch.Tensor]:
    """Rows ``p_j|i`` calibrated to ``perplexity`` by bisection on the precisions ``beta_i``.

    Args:
        dist2: ``[N, N]`` squared distances (float64 recommended).
        perplexity: target perplexity ``exp(H(P_i))``.
        tol: tolerance on the entropy (nats).
        max_iter: bisection steps (all rows are searched together).

    Returns:
        ``(P_cond [N, N], beta [N])``; each row sums to 1 and has ``p_i|i = 0``.
    """
    n = dist2.shape[0]
    target = math.log(perplexity)
    # shift each row by its smallest off-diagonal distance: p_j|i is unchanged, exp stays finite
    d = dist2.clone()
    d.fill_diagonal_(float("inf"))
    d = d - d.min(1, keepdim=True).values
    beta = torch.ones(n, dtype=d.dtype)
    finite = d[torch.isfinite(d)]
    if finite.numel() and float(finite.median()) > 0:
        beta = beta / float(finite.median())
    lo = torch.zeros(n, dtype=d.dtype)
    hi = torch.full((n,), float("inf"), dtype=d.dtype)
    p = None
    for _ in range(max_iter):
        w = torch.exp(-d * beta[:, None])
        s = w.sum(1, keepdim=True)
        p = w / s
        # H = log s + beta * E_p[d]  (d shifted: consistent, since the shift cancels in p)
        entropy = torch.log(s[:, 0]) + beta * (p * torch.nan_to_num(d, posinf=0.0)).sum(1)
        diff = entropy - target
        if bool((diff.abs() < tol).all()):
            break
        too_flat = diff > 0  # entropy too high: increase the precision
        lo = torch.where(too_flat, beta, lo)
        hi = torch.where(too_flat, hi, beta)
        beta = torch.where(torch.isinf(hi), beta * 2.0, (lo + hi) / 2.0)
    return p, beta


def joint_probabilities(x: torch.Tensor, perplexity: float, tol: float = 1e-5) -> torch.Tensor:
    """Symmetrised affinities ``P = (P_cond + P_cond^T) / 2N`` of the rows of ``x``."""
    x = x.to(torch.float64)
    p_cond, _ = conditional_probabilities(squared_distances(x), perplexity, tol)
    p = (p_cond + p_cond.T) / (2.0 * x.shape[0])
    return p.clamp_min_(1e-12)


def _student_t_kernel(y: torch.Tensor) -> torch.Tensor:
    """``(1 + |y_i - y_j|^2)^-1`` with a zero diagonal, computed in place (few N^2 passes)."""
    sq = (y * y).sum(1)
    num = (y @ y.T).mul_(-2.0).add_(sq[:, None]).add_(sq[None, :]).clamp_min_(0.0).add_(1.0).reciprocal_()
    return num.fill_diagonal_(0.0)


def _init_embedding(x: torch.Tensor, init: str, generator: torch.Generator) -> torch.Tensor:
    n = x.shape[0]
    if init == "random":
        return torch.randn(n, 2, generator=generator, dtype=torch.float64) * 1e-4
    if init != "pca":
        raise ValueError(f"init must be 'pca' or 'random', got {init!r}")
    xc = x.to(torch.float64) - x.to(torch.float64).mean(0)
    _, _, vh = torch.linalg.svd(xc, full_matrices=False)
    comps = vh[:2]
    if comps.shape[0] < 2:  # 1-D input: pad with a seeded random direction
        return torch.randn(n, 2, generator=generator, dtype=torch.float64) * 1e-4
    signs = torch.sign(comps.gather(1, comps.abs().argmax(1, keepdim=True)))
    y = xc @ (comps * signs).T
    std = y[:, 0].std()
    return y / (std if std > 0 else 1.0) * 1e-4


def tsne(x: torch.Tensor, *, perplexity: float = 30.0, n_iter: int = 1000, early_exaggeration: float = 12.0,
         exaggeration_iter: int = 250, learning_rate: float | str = "auto", init: str = "pca", seed: int = 0,
         min_gain: float = 0.01, tol: float = 1e-5) -> TSNEResult:
    """Embed the rows of ``x`` ``[N, D]`` in 2-D with exact t-SNE (see the module docstring).

    Args:
        x: the points (any float dtype; affinities are computed in float64).
        perplexity: effective number of neighbours (lowered to ``(N - 1) / 3`` if larger).
        n_iter: gradient steps in total (including the exaggeration phase).
        early_exaggeration: factor on ``P`` during the first ``exaggeration_iter`` steps.
        learning_rate: a float, or ``"auto"`` = ``max(N / early_exaggeration / 4, 50)``.
        init: ``"pca"`` (deterministic) or ``"random"`` (seeded by ``seed``).
        seed: seed of the ``torch.Generator`` used for a random initialisation.

    Returns:
        a :class:`TSNEResult`; ``embedding`` is float32 ``[N, 2]``.
    """
    x = torch.as_tensor(x).detach().cpu()
    if x.ndim != 2 or x.shape[0] < 3:
        raise ValueError(f"t-SNE needs a [N >= 3, D] matrix, got shape {list(x.shape)}")
    n = x.shape[0]
    perplexity = float(min(perplexity, max((n - 1) / 3.0, 1.0)))
    lr = max(n / early_exaggeration / 4.0, 50.0) if learning_rate == "auto" else float(learning_rate)
    gen = torch.Generator().manual_seed(int(seed))
    p = joint_probabilities(x, perplexity, tol).to(torch.float32)
    y = _init_embedding(x, init, gen).to(torch.float32)
    update = torch.zeros_like(y)
    gains = torch.ones_like(y)
    p_exag = p * early_exaggeration
    for it in range(n_iter):
        pe = p_exag if it < exaggeration_iter else p
        momentum = 0.5 if it < exaggeration_iter else 0.8
        num = _student_t_kernel(y)
        pq = torch.sub(pe, num, alpha=1.0 / float(num.sum())).mul_(num)  # (P - Q) * num
        grad = (pq.sum(1, keepdim=True) * y).sub_(pq @ y).mul_(4.0)
        same_sign = (grad > 0) == (update > 0)
        gains = torch.where(same_sign, gains * 0.8, gains + 0.2).clamp_min_(min_gain)
        update = momentum * update - lr * gains * grad
        y = y + update
        y = y - y.mean(0, keepdim=True)
    num = _student_t_kernel(y)
    q = (num / num.sum()).clamp_min(1e-12)
    kl = float((p * torch.log(p / q)).sum())
    return TSNEResult(embedding=y, kl_divergence=kl, perplexity=perplexity, n_iter=n_iter, learning_rate=lr)
