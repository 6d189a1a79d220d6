"""t-SNE embeddings for the paper's Fig. 1, by scikit-learn's :class:`~sklearn.manifold.TSNE`.

scikit-learn is an optional dependency: ``pip install "torchrl_diffil[analysis]"`` (or
``pip install scikit-learn``). Without it :func:`tsne` raises an ``ImportError`` that says so;
nothing else in the package needs it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["TSNEResult", "tsne", "require_sklearn", "ANALYSIS_EXTRA"]

#: the optional-dependency group of ``pyproject.toml`` that installs scikit-learn
ANALYSIS_EXTRA = "analysis"


def require_sklearn():
    """``sklearn.manifold.TSNE``, or an ``ImportError`` naming the extra that installs it."""
    try:
        from sklearn.manifold import TSNE
    except ImportError as err:
        raise ImportError(
            f"the t-SNE figure needs scikit-learn, an optional dependency: install it with "
            f"`pip install \"torchrl_diffil[{ANALYSIS_EXTRA}]\"` (or `pip install scikit-learn`)"
        ) from err
    return TSNE


@dataclass
class TSNEResult:
    """The embedding ``[N, 2]`` with what produced it."""

    embedding: torch.Tensor
    kl_divergence: float
    perplexity: float
    n_iter: int


def tsne(x: torch.Tensor, *, perplexity: float = 30.0, n_iter: int = 1000, seed: int = 0,
         init: str = "pca") -> TSNEResult:
    """Embed the rows of ``x`` ``[N, D]`` in 2-D with scikit-learn's t-SNE (Barnes-Hut).

    Args:
        x: the points.
        perplexity: effective number of neighbours, lowered to ``(N - 1) / 3`` when larger
            (too few points to calibrate against).
        n_iter: optimisation steps (scikit-learn's ``max_iter``, at least 250; scikit-learn's
            first 250 are its early-exaggeration phase).
        seed: scikit-learn's ``random_state``.
        init: ``"pca"`` or ``"random"``.

    Returns:
        a :class:`TSNEResult`; ``embedding`` is float32 ``[N, 2]``; ``kl_divergence`` is NaN
        when ``n_iter`` leaves no step after the early-exaggeration phase (scikit-learn then
        reports no divergence).
    """
    TSNE = require_sklearn()
    if n_iter < 250:
        raise ValueError(f"n_iter must be at least 250 (scikit-learn's t-SNE), got {n_iter}")
    x = np.asarray(torch.as_tensor(x).detach().cpu(), dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 3:
        raise ValueError(f"t-SNE needs a [N >= 3, D] matrix, got shape {list(x.shape)}")
    perplexity = float(min(perplexity, max((x.shape[0] - 1) / 3.0, 1.0)))
    model = TSNE(n_components=2, perplexity=perplexity, max_iter=int(n_iter), init=init, random_state=int(seed),
                 learning_rate="auto")
    emb = model.fit_transform(x)
    kl = float(model.kl_divergence_)
    if not kl < np.finfo(np.float64).max:  # its placeholder: no step after the exaggeration phase
        kl = float("nan")
    return TSNEResult(embedding=torch.from_numpy(np.ascontiguousarray(emb, dtype=np.float32)),
                      kl_divergence=kl, perplexity=perplexity, n_iter=int(n_iter))
