"""Every figure cpjax draws, in one place (matplotlib, Agg):

* :mod:`.figures` — the scenes and episodes: the paper's figures of scenarios 1 and 2
  (score histograms, snapshots, the episode GIF), a cell's worst episodes
  (:class:`~cpjax.plots.figures.Scene`, ``episode_snapshot``, ``episode_animation``), the
  coverage and δ × H panels;
* :mod:`.studies` — the study-level panels (the sweep's rate/coverage/cost against δ, the
  shift study's coverage and violations per level, the adaptive study's bars per region
  policy), drawn from the cells' metrics with the labels passed in;
* :mod:`.charts` — the report's inline SVG charts.

The studies, the report and the command line call these; nothing here runs a study or
reads a results folder.
"""
