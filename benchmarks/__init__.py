"""The drake_skin benchmark suite: ``python -m benchmarks`` or ``drake-skin bench``.

Each ``benchmarks/bench_*.py`` module defines functions named ``bench_*`` that
take no arguments and return a list of :class:`benchmarks.runner.Row`.  The
runner imports every module, runs every case, prints one table of medians and
writes the rows as JSON.  Timings are medians over repeats measured in one run;
goals are printed beside them, never asserted in tests.
"""
