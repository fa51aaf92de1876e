"""Sweeps: many seeded variants of a scenario, on local workers or on Ray, and their envelope.

- :mod:`drake_skin.sweep.spec`: the sweep spec (a scenario, the fields to vary
  by dotted path, a seed), its one-line errors, and the variants it makes;
- :mod:`drake_skin.sweep.runner`: running the variants (local worker processes
  or Ray tasks), ``results.csv``, resume;
- :mod:`drake_skin.sweep.report`: ``report.html``, the envelope of the peak
  contact forces per segment against ISO/TS 15066.

``drake-skin sweep`` (:mod:`drake_skin.cli.sweep`) is the command; docs/sweeps.md
the guide.
"""
