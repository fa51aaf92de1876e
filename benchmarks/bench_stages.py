"""Where a control tick goes: each stage's own time and the framework's remainder.

The tick diagram of ``bench_pipeline`` (all 45 segments pressed, readings and q
moving) is stepped with every Python callback wrapped in a timer: the stages'
``update`` / ``initialize`` and ``_calc_*`` output calculations, and the
``_on_*`` / ``_calc_*`` / ``_poll`` callbacks of drake_skin's other LeafSystems.  Times are
exclusive: a stage's time excludes the callbacks of other stages it triggers
by evaluating its inputs.  What is left of the Simulator step is the
framework: event dispatch, state copies (including Drake's deep-copy of
Python abstract state), caching and port plumbing.
"""

from __future__ import annotations

import time
from collections import defaultdict

from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import LeafSystem

from benchmarks.bench_pipeline import _tick_diagram
from benchmarks.runner import Row
from drake_skin.bus.sources import FrameSource
from drake_skin.controller.stage import Stage, StageSystem
from drake_skin.scenario import load_scenario

TICKS = 1000


class StageTimer:
    """Exclusive wall time per stage or LeafSystem class, from wrapped callbacks."""

    def __init__(self):
        self.totals: dict[str, float] = defaultdict(float)
        self._stack: list[float] = []
        self._patched: list[tuple[type, str, object]] = []

    def _wrap(self, label: str, fn):
        totals, stack = self.totals, self._stack

        def timed(*args, **kwargs):
            stack.append(0.0)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - t0
                children = stack.pop()
                totals[label] += elapsed - children
                if stack:
                    stack[-1] += elapsed

        return timed

    def patch(self) -> None:
        """Wrap the callbacks of every stage and drake_skin LeafSystem class (before
        building: a StageSystem binds its stage's methods when it is made)."""
        for cls in (*_subclasses(LeafSystem), *_subclasses(Stage)):
            if not cls.__module__.startswith(("drake_skin", "benchmarks")):
                continue
            if cls is StageSystem:  # the adapter's time is the framework's
                continue
            label = "skin source (test)" if issubclass(cls, FrameSource) else cls.__name__
            for name, fn in list(vars(cls).items()):
                if callable(fn) and (name in ("update", "initialize")
                                     or name.startswith(("_on_", "_calc_", "_poll"))):
                    self._patched.append((cls, name, fn))
                    setattr(cls, name, self._wrap(label, fn))

    def restore(self) -> None:
        for cls, name, fn in reversed(self._patched):
            setattr(cls, name, fn)
        self._patched.clear()


def _subclasses(cls: type) -> list[type]:
    out = []
    for sub in cls.__subclasses__():
        out.append(sub)
        out.extend(_subclasses(sub))
    return out


def stage_breakdown(ticks: int = TICKS) -> tuple[dict[str, float], float]:
    """(exclusive µs per tick by stage class, whole Simulator step µs per tick)."""
    import drake_skin.run.builder  # noqa: F401  (imports every stage's class)

    timer = StageTimer()
    timer.patch()
    try:
        scenario = load_scenario()
        diagram, _ = _tick_diagram(scenario, moving=True)
        simulator = Simulator(diagram)
        simulator.Initialize()
        simulator.AdvanceTo(0.3)  # past the hold-back
        timer.totals.clear()
        t = simulator.get_context().get_time()
        t0 = time.perf_counter()
        for _ in range(ticks):
            t += 1e-3
            simulator.AdvanceTo(t)
        whole = (time.perf_counter() - t0) / ticks * 1e6
    finally:
        timer.restore()
    return {k: v / ticks * 1e6 for k, v in timer.totals.items()}, whole


def bench_breakdown() -> list[Row]:
    stages, whole = stage_breakdown()
    source = stages.pop("skin source (test)", 0.0)
    rows = [Row(f"stages/{name}", us, "us", note="exclusive time of its callbacks per tick")
            for name, us in sorted(stages.items(), key=lambda kv: -kv[1])]
    framework = whole - source - sum(stages.values())
    rows.append(Row("stages/framework (remainder)", framework, "us",
                    note="dispatch, state copies, caching, port plumbing, the stage "
                         "adapter (timers included)"))
    rows.append(Row("stages/whole tick (timed)", whole - source, "us",
                    note=f"minus the test source's {source:.0f} us; timer overhead included"))
    return rows
