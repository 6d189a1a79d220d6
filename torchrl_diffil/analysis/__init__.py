"""Analysis of finished runs: reports over many runs, figures of one run.

The top layer of the package: it may import every other layer (trainers, data, envs,
transforms, objectives, modules); nothing in the package imports it (only the recipes and
benchmarks do).

Many runs (``recipes/report.py``):

* :mod:`.results` — finding the runs (``metrics.json`` and result JSONs) and what each is worth;
* :mod:`.tables` — the Table-1-style cells over seeds, the cost, equal-steps and per-run tables;
* :mod:`.report` — the learning curves per scenario and the written report;
* :mod:`.curves` — one run's learning curve and the reference lines (expert, paper);
* :mod:`.paper` — the paper's Table 1 numbers and the shipped experts' table.

One run, from its checkpoint (``recipes/analyze.py``):

* :mod:`.runs` — :func:`~.runs.load_run`: a run directory rebuilt with the trainer's builders;
* :mod:`.episodes` — episodes of the buffers; the TL and TR episodes the figures draw;
* :mod:`.features` — features, labels and rewards (through the run's reward transform);
* :mod:`.tsne` — scikit-learn's t-SNE (the optional ``analysis`` extra);
* :mod:`.figures` — the paper's Fig. 1 (t-SNE), Fig. 2 / 7 (image mapping), Fig. 7 /
  Appendix D (reward analysis), a module each.

Shared: :mod:`.common` (scenario titles, method and buffer labels, ``json_safe``),
:mod:`.plotting` (headless matplotlib); :mod:`.gallery` renders the environments.
"""
