"""legged_firl.eval: rollouts of a checkpoint, their metrics, reports and plots, and multi-seed comparison.

- :mod:`~legged_firl.eval.evaluate`: ``play`` (what ``scripts/play.py`` runs): episodes of a checkpoint.
- :mod:`~legged_firl.eval.episode`: ``EpisodeRecord``, what one episode logged.
- :mod:`~legged_firl.eval.metrics`: ``summarize_episode``, ``aggregate``, ``write_report``
  (``metrics.json`` + ``episodes.csv``); the metric definitions.
- :mod:`~legged_firl.eval.plots`: visitation, trajectory, cost-histogram, Pareto and sweep PNGs.
- :mod:`~legged_firl.eval.runs`: an evaluated run read back from its report.
- :mod:`~legged_firl.eval.compare`: mean ± 95% CI over seeds, baseline normalisation, tables.
- :mod:`~legged_firl.eval.stats`: exact small-sample tests between two groups of runs.

Submodules are not imported here, so ``import legged_firl.eval`` stays cheap (no matplotlib).
"""
