"""legged_firl.eval: metrics, reports, plots, multi-seed comparison and sweeps of evaluated runs.

- :mod:`~legged_firl.eval.metrics`: ``EpisodeRecord``, ``summarize_episode``, ``aggregate``,
  ``write_report`` (``metrics.json`` + ``episodes.csv``); the metric definitions.
- :mod:`~legged_firl.eval.plots`: visitation, trajectory, cost-histogram and Pareto PNGs.
- :mod:`~legged_firl.eval.compare`: mean ± 95% CI over seeds, baseline normalisation, tables.
- :mod:`~legged_firl.eval.sweep`: grid × seeds planning and execution of train.py + play.py.

Submodules are not imported here, so ``import legged_firl.eval`` stays cheap (no matplotlib).
"""
