"""Fixtures for every test."""

import can
import pytest
from hypothesis import settings
from support.processes import reaped  # noqa: F401 (a fixture for the process tests)

# Deterministic property tests: the same examples on every run and machine, no
# example database carried between runs.
settings.register_profile("drake_skin", derandomize=True, database=None, deadline=None)
settings.load_profile("drake_skin")


@pytest.fixture(autouse=True)
def no_bus_left_open(monkeypatch):
    """Fails a test that leaves a python-can bus open (and closes it)."""
    created: list[can.BusABC] = []
    original = can.BusABC.__init__

    def tracking_init(self, *args, **kwargs):
        created.append(self)
        original(self, *args, **kwargs)

    monkeypatch.setattr(can.BusABC, "__init__", tracking_init)
    yield
    leaked = [bus for bus in created if not bus._is_shutdown]
    for bus in leaked:
        bus.shutdown()
    assert not leaked, f"buses left open: {[bus.channel_info for bus in leaked]}"
