"""The paper's analysis figures of one trained run, one module each:

* :mod:`.feature_tsne` — Fig. 1: t-SNE of sequence and per-frame features (:func:`plot_tsne`);
* :mod:`.image_mapping` — Fig. 2 / 7: learner frames beside their nearest source-expert
  frames (:func:`plot_image_mapping`);
* :mod:`.reward_analysis` — Fig. 7 / Appendix D: labels and rewards along an episode
  (:func:`plot_reward_analysis`).

Each takes a run rebuilt by :func:`~torchrl_diffil.analysis.runs.load_run` and an output
path, writes a PNG of a fixed size and returns the numbers behind it::

    from torchrl_diffil.analysis.runs import load_run
    from torchrl_diffil.analysis import figures

    run = load_run("runs/diffil/cs-to-pend/diffil/seed0")
    figures.plot_tsne(run, "tsne.png")
    figures.plot_image_mapping(run, "image_mapping.png")
    figures.plot_reward_analysis(run, "reward_analysis.png")

(or ``python recipes/analyze.py <run_dir>``). Which episodes they draw is in
:mod:`~torchrl_diffil.analysis.episodes`, how features, labels and rewards are computed in
:mod:`~torchrl_diffil.analysis.features`.
"""
from ._style import FIGURE_DPI
from .feature_tsne import TSNE_SIZE, plot_tsne
from .image_mapping import image_mapping_size, plot_image_mapping
from .reward_analysis import REWARD_SIZE, episode_summary, plot_reward_analysis

__all__ = ["plot_tsne", "plot_image_mapping", "plot_reward_analysis", "episode_summary", "TSNE_SIZE",
           "REWARD_SIZE", "image_mapping_size", "FIGURE_DPI"]
