"""The stage protocol, and the one adapter that makes a LeafSystem of any stage.

A controller stage is a plain Python object (no Drake system) that declares

- ``name``: its system's name in the diagram;
- ``inputs``: :class:`Input` ports (a vector of a size, or an abstract value);
- ``state``: :class:`Var` variables (a numeric array, or any Python object held
  copy-on-write: never modified in place, replaced by a new object);
- ``period``: how often ``update`` runs (0: never; the stage is then a function
  of its inputs);
- ``outputs``: :class:`Output` ports, each either a state variable served as is
  or a ``calc`` of the state and the inputs it names in ``reads``;
- ``update(t, state, inputs)``: the one step function.  ``state[name]`` is the
  variable's value after the step: a numeric variable's array starts as a copy
  of its value before the step and is written in place; an object variable is
  replaced by assigning ``state[name] = new``.  ``inputs[name]`` evaluates an
  input (None for an optional input that is not connected).  It returns
  :data:`UNCHANGED` when it changed nothing (Drake then keeps the state as it
  was, without copying it back), else None;
- ``initialize(state, inputs)`` (optional): the same, once, when a simulation
  is initialized.

:class:`StageSystem` turns a stage into a LeafSystem with exactly these ports,
state and events: a periodic discrete update when every variable is numeric,
a periodic unrestricted update when one is an object (Drake applies those
before the discrete ones at the same time, and the stages are written for that
order).  :func:`build_stage_diagram` builds a Diagram from a table of stages and
their connections (:class:`StageTable`); the controller's table is
:func:`drake_skin.controller.pipeline.controller_table`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    Context,
    Diagram,
    DiagramBuilder,
    DiscreteValues,
    EventStatus,
    LeafSystem,
    State,
    System,
)

#: What ``Stage.update`` returns when it changed nothing.
UNCHANGED = EventStatus.DidNothing()


@dataclass(frozen=True)
class Input:
    """An input port: a vector of ``size``, or an abstract value like ``model``."""

    name: str
    size: int | None = None
    model: Any = None
    #: May stay unconnected: ``inputs[name]`` is then None.
    optional: bool = False


@dataclass(frozen=True)
class Var:
    """A state variable: ``initial`` a numeric array (discrete state) or any
    other Python object (abstract state, replaced on change, never mutated)."""

    name: str
    initial: Any

    @property
    def numeric(self) -> bool:
        return isinstance(self.initial, np.ndarray)


@dataclass(frozen=True)
class Output:
    """An output port: the state variable ``state`` as it is, or ``calc``.

    ``calc(state, inputs, out)`` writes the value into ``out`` (the port's
    value: a numpy view of a vector port, the object of an abstract one) or
    returns a new value.  It may read the stage's state and the inputs named in
    ``reads`` (Drake's prerequisites: it is recomputed when they change).
    ``size`` (a vector port) or ``model`` (an abstract one: a value, or a
    function that makes a fresh one) give the port's type; a state output has
    its variable's.
    """

    name: str
    state: str | None = None
    calc: Callable | None = None
    reads: tuple[str, ...] = ()
    size: int | None = None
    model: Any = None


class Stage:
    """Base class of the controller's stages (see the module docstring).

    A subclass sets ``name``, ``period``, ``inputs``, ``state`` and ``outputs``
    (usually in ``__init__``, from its configuration) and implements ``update``
    when its period is not zero.
    """

    name: str = "stage"
    period: float = 0.0
    inputs: tuple[Input, ...] = ()
    state: tuple[Var, ...] = ()
    outputs: tuple[Output, ...] = ()
    #: ``initialize(state, inputs)``, or None: nothing to do at initialization.
    initialize: Callable | None = None

    def update(self, t: float, state, inputs) -> EventStatus | None:
        """One step at time ``t`` (see the module docstring)."""
        raise NotImplementedError(f"{type(self).__name__} has a period but no update")


class InputReader:
    """``inputs[name]``: an input's value in one context, by a function of the
    context per input name (None for an unconnected optional input)."""

    __slots__ = ("_readers", "_context")

    def __init__(self, readers: dict[str, Callable[[Context], Any]], context: Context):
        self._readers, self._context = readers, context

    def __getitem__(self, name: str):
        return self._readers[name](self._context)

    @property
    def time(self) -> float:
        """The context's time [s] (for an output that depends on it)."""
        return self._context.get_time()


class StateReader:
    """A stage's variables as a context holds them, by name (read only: outputs).

    ``variables``: name -> (numeric, state index); the same for the targets below."""

    __slots__ = ("_vars", "_context")

    def __init__(self, variables: dict, context: Context):
        self._vars, self._context = variables, context

    def __getitem__(self, name: str):
        numeric, index = self._vars[name]
        if numeric:
            return self._context.get_discrete_state(index).value()
        return self._context.get_abstract_state(index).get_value()


class DiscreteTarget:
    """The numeric variables being updated (a discrete update's DiscreteValues)."""

    __slots__ = ("_vars", "_target")

    def __init__(self, variables: dict, target: DiscreteValues):
        self._vars, self._target = variables, target

    def __getitem__(self, name: str) -> np.ndarray:
        return self._target.get_mutable_value(self._vars[name][1])

    def __setitem__(self, name: str, value) -> None:
        self._target.get_mutable_value(self._vars[name][1])[:] = value


class StateTarget:
    """Every variable being updated (an unrestricted update's State)."""

    __slots__ = ("_vars", "_target")

    def __init__(self, variables: dict, target: State):
        self._vars, self._target = variables, target

    def __getitem__(self, name: str):
        numeric, index = self._vars[name]
        if numeric:
            return self._target.get_mutable_discrete_state(index).get_mutable_value()
        return self._target.get_abstract_state(index).get_value()

    def __setitem__(self, name: str, value) -> None:
        numeric, index = self._vars[name]
        if numeric:
            self._target.get_mutable_discrete_state(index).get_mutable_value()[:] = value
        elif value is not self._target.get_abstract_state(index).get_value():
            self._target.get_mutable_abstract_state(index).set_value(value)


def optional_reader(port) -> Callable[[Context], Any]:
    """A reader of an optional input port: its value, or None when it has none."""
    return lambda context: port.Eval(context) if port.HasValue(context) else None


def allocator(model) -> Callable[[], AbstractValue]:
    """A function making a fresh AbstractValue of ``model`` (a value, or a function
    making one)."""
    if callable(model):
        return lambda: AbstractValue.Make(model())
    return lambda: AbstractValue.Make(model)


class StageSystem(LeafSystem):
    """The LeafSystem of a :class:`Stage`: its ports, state and events, nothing else.

    ``StageSystem(stage)``; ``system.stage`` is the stage.  Port handles by
    name: ``GetInputPort(name)`` / ``GetOutputPort(name)``.  The system's type
    is a subclass named after the stage's class (``SegmentMapper`` ...), so
    that a drawn diagram and an error message name the stage.
    """

    def __new__(cls, stage: Stage, *args, **kwargs):
        if cls is StageSystem:
            cls = _system_class(type(stage))
        return super().__new__(cls)

    def __init__(self, stage: Stage):
        super().__init__()
        self.stage = stage
        self.set_name(stage.name)
        self._ports: dict[str, object] = {}
        self._readers: dict[str, Callable[[Context], Any]] = {}
        for spec in stage.inputs:
            if spec.size is not None:
                port = self.DeclareVectorInputPort(spec.name, spec.size)
            else:
                port = self.DeclareAbstractInputPort(spec.name, allocator(spec.model)())
            self._ports[spec.name] = port
            self._readers[spec.name] = optional_reader(port) if spec.optional else port.Eval
        self._vars: dict[str, tuple[bool, int]] = {}
        for var in stage.state:
            if var.numeric:
                index = self.DeclareDiscreteState(np.asarray(var.initial, float))
            else:
                index = self.DeclareAbstractState(AbstractValue.Make(var.initial))
            self._vars[var.name] = (var.numeric, index)
        self._unrestricted = any(not numeric for numeric, _ in self._vars.values())
        for spec in stage.outputs:
            self._declare_output(spec)
        if stage.period > 0.0:
            if self._unrestricted:
                self.DeclarePeriodicUnrestrictedUpdateEvent(stage.period, 0.0,
                                                            self._on_unrestricted)
            else:
                self.DeclarePeriodicDiscreteUpdateEvent(stage.period, 0.0, self._on_discrete)
        if stage.initialize is not None:
            if self._unrestricted:
                self.DeclareInitializationUnrestrictedUpdateEvent(self._on_init_unrestricted)
            else:
                self.DeclareInitializationDiscreteUpdateEvent(self._on_init_discrete)

    def _ticket(self, name: str):
        if name in self._vars:
            numeric, index = self._vars[name]
            return (self.discrete_state_ticket(index) if numeric
                    else self.abstract_state_ticket(index))
        return self.input_port_ticket(self._ports[name].get_index())

    def _declare_output(self, spec: Output) -> None:
        if spec.state is not None:
            numeric, index = self._vars[spec.state]
            self.DeclareStateOutputPort(spec.name, index)
            return
        prerequisites = {self._ticket(name) for name in (*self._vars, *spec.reads)}
        if not prerequisites:
            prerequisites = {self.nothing_ticket()}
        calc = spec.calc
        variables, readers = self._vars, self._readers
        if spec.size is not None:
            def vector(context: Context, output) -> None:
                out = output.get_mutable_value()
                value = calc(StateReader(variables, context), InputReader(readers, context), out)
                if value is not None:
                    out[:] = value

            self.DeclareVectorOutputPort(spec.name, spec.size, vector,
                                         prerequisites_of_calc=prerequisites)
            return

        def abstract(context: Context, output: AbstractValue) -> None:
            value = calc(StateReader(variables, context), InputReader(readers, context),
                         output.get_mutable_value())
            if value is not None:
                output.set_value(value)

        self.DeclareAbstractOutputPort(spec.name, allocator(spec.model), abstract,
                                       prerequisites_of_calc=prerequisites)

    def _on_discrete(self, context: Context, discrete_state: DiscreteValues):
        return self.stage.update(context.get_time(), DiscreteTarget(self._vars, discrete_state),
                          InputReader(self._readers, context))

    def _on_unrestricted(self, context: Context, state: State):
        return self.stage.update(context.get_time(), StateTarget(self._vars, state),
                          InputReader(self._readers, context))

    def _on_init_discrete(self, context: Context, discrete_state: DiscreteValues) -> None:
        self.stage.initialize(DiscreteTarget(self._vars, discrete_state),
                              InputReader(self._readers, context))

    def _on_init_unrestricted(self, context: Context, state: State) -> None:
        self.stage.initialize(StateTarget(self._vars, state), InputReader(self._readers, context))

    def state_of(self, context: Context):
        """The stage's variables in this system's context (or its root's), read only:
        ``system.state_of(context)[name]``."""
        try:
            self.ValidateContext(context)
        except RuntimeError:
            context = self.GetMyContextFromRoot(context)
        return StateReader(self._vars, context)


_SYSTEM_CLASSES: dict[type, type] = {}


def _system_class(stage_class: type) -> type:
    """The StageSystem subclass named after a stage class (one per class)."""
    made = _SYSTEM_CLASSES.get(stage_class)
    if made is None:
        made = _SYSTEM_CLASSES[stage_class] = type(
            stage_class.__name__, (StageSystem,),
            {"__module__": stage_class.__module__, "__qualname__": stage_class.__qualname__,
             "__doc__": f"The LeafSystem of a :class:`{stage_class.__name__}` (StageSystem)."})
    return made


# --------------------------------------------------------------------------- tables


@dataclass
class StageTable:
    """The stages of a diagram and how they connect.

    - ``systems``: name -> a :class:`Stage` (wrapped in a :class:`StageSystem`) or
      any Drake system (e.g. a C++ Adder), in the order they are added;
    - ``connections``: ``(source, output, destination, input)`` rows, by system
      name and port name;
    - ``inputs``: the diagram's inputs, name -> the ``(system, input)`` ports it feeds;
    - ``outputs``: the diagram's outputs, name -> the ``(system, output)`` it exports.
    """

    systems: dict[str, Stage | System] = field(default_factory=dict)
    connections: list[tuple[str, str, str, str]] = field(default_factory=list)
    inputs: dict[str, list[tuple[str, str]]] = field(default_factory=dict)
    outputs: dict[str, tuple[str, str]] = field(default_factory=dict)

    def add(self, stage: Stage | System, *, name: str | None = None) -> str:
        """Adds a stage (or system) under ``name`` (default its own); returns the name."""
        name = name or (stage.name if isinstance(stage, Stage) else stage.get_name())
        if name in self.systems:
            raise ValueError(f"two systems named {name!r} in one stage table")
        self.systems[name] = stage
        return name

    def connect(self, source: str, output: str, destination: str,
                input: str | None = None) -> None:  # noqa: A002 (Drake's word)
        """Connects ``source``'s ``output`` to ``destination``'s ``input`` (default:
        the input of the same name)."""
        self.connections.append((source, output, destination, input or output))

    def export_input(self, name: str, *ports: tuple[str, str]) -> None:
        """The diagram input ``name`` feeds these ``(system, input)`` ports."""
        self.inputs.setdefault(name, []).extend(ports)

    def export_output(self, system: str, output: str, name: str | None = None) -> None:
        """Exports ``system``'s ``output`` as the diagram output ``name`` (default the same)."""
        self.outputs[name or output] = (system, output)

    def export_all_outputs(self, system: str, *, skip: Sequence[str] = ()) -> None:
        """Exports every output of a :class:`Stage` under its own name (but ``skip``)."""
        for spec in self.systems[system].outputs:
            if spec.name not in skip:
                self.export_output(system, spec.name)


def build_stage_diagram(table: StageTable, name: str = "diagram") -> Diagram:
    """The Diagram of a :class:`StageTable`: one system per entry, wired as listed."""
    builder = DiagramBuilder()
    added = {}
    for key, entry in table.systems.items():
        system = StageSystem(entry) if isinstance(entry, Stage) else entry
        added[key] = builder.AddNamedSystem(key, system)
    for source, output, destination, input_name in table.connections:
        builder.Connect(added[source].GetOutputPort(output),
                        added[destination].GetInputPort(input_name))
    for export, ports in table.inputs.items():
        first, *rest = ports
        port = added[first[0]].GetInputPort(first[1])
        builder.ExportInput(port, export)
        for system, input_name in rest:
            builder.ConnectToSame(port, added[system].GetInputPort(input_name))
    for export, (system, output) in table.outputs.items():
        builder.ExportOutput(added[system].GetOutputPort(output), export)
    diagram = builder.Build()
    diagram.set_name(name)
    return diagram


__all__ = ["UNCHANGED", "DiscreteTarget", "Input", "InputReader", "Output", "Stage",
           "StageSystem", "StageTable", "StateReader", "StateTarget", "Var", "allocator",
           "build_stage_diagram", "optional_reader"]
