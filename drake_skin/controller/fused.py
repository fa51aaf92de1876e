"""One LeafSystem that runs every stage of a stage table: the same numbers, less dispatch.

:func:`drake_skin.controller.stage.build_stage_diagram` makes one LeafSystem
per stage; each costs Drake <-> Python dispatch per tick (its events, its
ports across the diagram, its sub-context).  :class:`FusedStages` runs the
same :class:`~drake_skin.controller.stage.StageTable` in one system, with
nothing in it that knows a particular stage:

- every stage's state variables are the system's state (same kinds);
- every stage output is a cache entry of the system (its prerequisites: the
  stage's state and the sources of the inputs its ``calc`` reads), or the
  state variable itself for a state output; a stage's input reads its source:
  a table input (a port of this system), a state variable or a cache entry;
- the stages' updates run in one event per (period, kind): the unrestricted
  ones first, then the discrete ones, each reading the context before its
  phase, as Drake runs the separate systems; so the outputs equal the stage
  diagram's, number for number (``tests/controller/test_fused.py``).

Every table entry must be a :class:`~drake_skin.controller.stage.Stage` (a C++
system in the table needs the stage diagram).  ``controller: {fused: true}``
selects this form in :func:`drake_skin.run.builder.build_controller`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    Context,
    DiscreteValues,
    EventStatus,
    LeafSystem,
    State,
    ValueProducer,
)

from drake_skin.controller.stage import (
    UNCHANGED,
    DiscreteTarget,
    InputReader,
    Stage,
    StageTable,
    StateReader,
    StateTarget,
    allocator,
    optional_reader,
)


class FusedStages(LeafSystem):
    """Every stage of ``table`` in one LeafSystem, with the table's inputs and outputs.

    ``FusedStages(table, name=...)``; ``system.stages`` are the table's stages by
    name; ``system.state_of(context, stage_name)[var]`` reads a stage variable.
    """

    def __init__(self, table: StageTable, *, name: str = "fused_stages"):
        super().__init__()
        self.set_name(name)
        for key, entry in table.systems.items():
            if not isinstance(entry, Stage):
                raise TypeError(f"the fused form runs stages only; {key!r} is a "
                                f"{type(entry).__name__} (build the stage diagram instead)")
        self.stages: dict[str, Stage] = dict(table.systems)
        self._vars: dict[str, dict[str, tuple[bool, int]]] = {}
        for key, stage in self.stages.items():
            self._vars[key] = {}
            for var in stage.state:
                if var.numeric:
                    index = self.DeclareDiscreteState(np.asarray(var.initial, float))
                else:
                    index = self.DeclareAbstractState(AbstractValue.Make(var.initial))
                self._vars[key][var.name] = (var.numeric, index)
        # Each stage input's source (an exported port, another stage's output, or
        # none) and each reader's function of the context.
        self._ports = {}
        fed: dict[tuple[str, str], tuple] = {}
        for export, ports in table.inputs.items():
            spec = self._input_spec(*ports[0])
            port = (self.DeclareVectorInputPort(export, spec.size) if spec.size is not None
                    else self.DeclareAbstractInputPort(export, allocator(spec.model)()))
            self._ports[export] = port
            for stage_input in ports:
                fed[stage_input] = ("port", port)
        for source, output, destination, input_name in table.connections:
            fed[(destination, input_name)] = ("output", source, output)
        self._fed = fed
        self._signals: dict[tuple[str, str], tuple[Callable, object]] = {}
        self._readers: dict[str, dict[str, Callable]] = {}
        for key in self.stages:
            self._readers[key] = {spec.name: self._reader(key, spec)
                                  for spec in self.stages[key].inputs}
        for export, (key, output) in table.outputs.items():
            self._declare_output(export, key, output)
        self._declare_events()

    # ------------------------------------------------------------------ wiring

    def _input_spec(self, key: str, name: str):
        for spec in self.stages[key].inputs:
            if spec.name == name:
                return spec
        raise ValueError(f"stage {key!r} has no input {name!r}")

    def _output_spec(self, key: str, name: str):
        for spec in self.stages[key].outputs:
            if spec.name == name:
                return spec
        raise ValueError(f"stage {key!r} has no output {name!r}")

    def _reader(self, key: str, spec) -> Callable[[Context], object]:
        """A function of the context giving the value of stage ``key``'s input."""
        source = self._fed.get((key, spec.name))
        if source is None:
            if spec.optional:
                return lambda context: None
            raise ValueError(f"stage {key!r}'s input {spec.name!r} is not connected")
        if source[0] == "port":
            port = source[1]
            return optional_reader(port) if spec.optional else port.Eval
        return self._signal(source[1], source[2])[0]

    def _ticket(self, key: str, input_name: str):
        """The dependency ticket of the source of stage ``key``'s input."""
        source = self._fed.get((key, input_name))
        if source is None:
            return self.nothing_ticket()
        if source[0] == "port":
            return self.input_port_ticket(source[1].get_index())
        return self._signal(source[1], source[2])[1]

    def _state_ticket(self, key: str, var: str):
        numeric, index = self._vars[key][var]
        return self.discrete_state_ticket(index) if numeric else self.abstract_state_ticket(index)

    def _signal(self, key: str, output: str) -> tuple[Callable, object]:
        """``(read(context), ticket)`` of stage ``key``'s output (made once)."""
        made = self._signals.get((key, output))
        if made is not None:
            return made
        spec = self._output_spec(key, output)
        if spec.state is not None:
            numeric, index = self._vars[key][spec.state]
            read = ((lambda context: context.get_discrete_state(index).value()) if numeric
                    else (lambda context: context.get_abstract_state(index).get_value()))
            made = (read, self._state_ticket(key, spec.state))
        else:
            tickets = {self._state_ticket(key, var) for var in self._vars[key]}
            tickets |= {self._ticket(key, name) for name in spec.reads}
            made = self._cache(key, spec, tickets or {self.nothing_ticket()})
        self._signals[(key, output)] = made
        return made

    def _cache(self, key: str, spec, tickets: set) -> tuple[Callable, object]:
        """A cache entry computing a ``calc`` output of stage ``key``."""
        calc, variables = spec.calc, self._vars[key]
        readers = self._readers
        if spec.size is not None:
            size = spec.size

            def allocate():
                return AbstractValue.Make(np.zeros(size))
        else:
            allocate = allocator(spec.model)

        def compute(context: Context, value: AbstractValue) -> None:
            out = value.get_mutable_value()
            new = calc(StateReader(variables, context), InputReader(readers[key], context), out)
            if new is not None:
                if spec.size is not None:
                    out[:] = new
                else:
                    value.set_value(new)

        entry = self.DeclareCacheEntry(f"{key}.{spec.name}", ValueProducer(allocate, compute),
                                       tickets)
        return entry.Eval, entry.ticket()

    def _declare_output(self, export: str, key: str, output: str) -> None:
        spec = self._output_spec(key, output)
        if spec.state is not None:
            self.DeclareStateOutputPort(export, self._vars[key][spec.state][1])
            return
        read, ticket = self._signal(key, output)
        if spec.size is not None:
            self.DeclareVectorOutputPort(
                export, spec.size, lambda context, out: out.SetFromVector(read(context)),
                prerequisites_of_calc={ticket})
        else:
            self.DeclareAbstractOutputPort(
                export, allocator(spec.model),
                lambda context, out: out.set_value(read(context)),
                prerequisites_of_calc={ticket})

    # ------------------------------------------------------------------ events

    def _declare_events(self) -> None:
        groups: dict[tuple[float, bool], list[str]] = {}
        init: dict[bool, list[str]] = {}
        for key, stage in self.stages.items():
            unrestricted = any(not numeric for numeric, _ in self._vars[key].values())
            if stage.period > 0.0:
                groups.setdefault((stage.period, unrestricted), []).append(key)
            if stage.initialize is not None:
                init.setdefault(unrestricted, []).append(key)
        for (period, unrestricted), keys in groups.items():
            if unrestricted:
                self.DeclarePeriodicUnrestrictedUpdateEvent(
                    period, 0.0, self._updates(keys, StateTarget))
            else:
                self.DeclarePeriodicDiscreteUpdateEvent(
                    period, 0.0, self._updates(keys, DiscreteTarget))
        if True in init:
            self.DeclareInitializationUnrestrictedUpdateEvent(
                self._initializations(init[True], StateTarget))
        if False in init:
            self.DeclareInitializationDiscreteUpdateEvent(
                self._initializations(init[False], DiscreteTarget))

    def _updates(self, keys: list[str], target_type) -> Callable:
        """The event callback running these stages' updates on one target."""
        steps = [(self.stages[key].update, self._vars[key], self._readers[key])
                 for key in keys]

        def on_event(context: Context, target: State | DiscreteValues) -> EventStatus:
            t = context.get_time()
            changed = False
            for update, variables, readers in steps:
                if update(t, target_type(variables, target),
                          InputReader(readers, context)) is not UNCHANGED:
                    changed = True
            return EventStatus.Succeeded() if changed else UNCHANGED

        return on_event

    def _initializations(self, keys: list[str], target_type) -> Callable:
        steps = [(self.stages[key].initialize, self._vars[key], self._readers[key])
                 for key in keys]

        def on_init(context: Context, target: State | DiscreteValues) -> None:
            for initialize, variables, readers in steps:
                initialize(target_type(variables, target), InputReader(readers, context))

        return on_init

    # ------------------------------------------------------------------ access

    def state_of(self, context: Context, stage: str) -> StateReader:
        """Stage ``stage``'s variables in this system's context (or its root's)."""
        try:
            self.ValidateContext(context)
        except RuntimeError:
            context = self.GetMyContextFromRoot(context)
        return StateReader(self._vars[stage], context)


__all__ = ["FusedStages"]
