"""A tiny sweep, run once for the runner's and the report's tests.

Four variants of ``push`` cut to 0.6 s (the finger touches segment 24 at
0.48 s): a grid of two press depths, one of them negative (so two variants
fail validation), two seeded draws of the approach spot each, on two local
worker processes.
"""

import pytest
from sweep_support import write_spec


@pytest.fixture(scope="session")
def tiny_spec_path(tmp_path_factory):
    return write_spec(tmp_path_factory.mktemp("spec"))


@pytest.fixture(scope="session")
def local_sweep(tiny_spec_path, tmp_path_factory):
    """(spec, result) of the tiny sweep run on 2 local workers."""
    from drake_skin.sweep.runner import run_sweep
    from drake_skin.sweep.spec import load_spec

    spec = load_spec(tiny_spec_path)
    return spec, run_sweep(spec, tmp_path_factory.mktemp("local"), workers=2)
