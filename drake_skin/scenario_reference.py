"""The scenario reference: every field of :class:`~drake_skin.scenario.Scenario`, generated.

One section per config class reachable from ``Scenario`` (in the order a
depth-first walk of the fields meets them), one table row per field: its
dotted path(s) in a scenario, its type, its default in ``Scenario()``, its
declared rule (:mod:`drake_skin.checks`) and the comment written above it in
the source (read with :mod:`tokenize`, so the reference says what the code
says)::

    python -m drake_skin.scenario_reference > docs/scenario_reference.md

``tests/test_scenario_reference.py`` fails when the committed file differs from
:func:`scenario_reference`.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import io
import json
import math
import re
import sys
import textwrap
import tokenize
import types
import typing
from collections.abc import Iterator

from drake_skin.checks import rule_of
from drake_skin.scenario import Scenario

#: How a path names every item of a list, and every entry of a dict.
LIST_ITEM, DICT_ENTRY = "[]", ".<key>"

_YAML_WORDS = {"true", "false", "yes", "no", "on", "off", "y", "n", "null", "~"}


@dataclasses.dataclass
class _Section:
    """One config class: where it sits in a scenario, and its instance at each place."""

    cls: type
    places: list[str] = dataclasses.field(default_factory=list)
    instances: list[object] = dataclasses.field(default_factory=list)
    tagged: list[bool] = dataclasses.field(default_factory=list)  # chosen by YAML tag there


def _is_config(tp) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _args(tp) -> tuple:
    return typing.get_args(tp)


def _is_union(tp) -> bool:
    return typing.get_origin(tp) in (typing.Union, types.UnionType)


def _nested(tp, path: str) -> Iterator[tuple[type, str, bool]]:
    """``(config class, path, by tag)`` of every config a field of type ``tp`` at
    ``path`` may hold."""
    origin = typing.get_origin(tp)
    if _is_config(tp):
        yield tp, path, False
    elif _is_union(tp):
        members = [a for a in _args(tp) if a is not type(None)]
        tagged = sum(_is_config(a) for a in members) > 1
        for a in members:
            yield from ((c, p, t or tagged) for c, p, t in _nested(a, path))
    elif origin in (list, tuple):
        for a in _args(tp):
            yield from _nested(a, path + LIST_ITEM)
    elif origin is dict:
        yield from _nested(_args(tp)[1], path + DICT_ENTRY)


def _sections(root: type = Scenario) -> list[_Section]:
    """The config classes below ``root`` in depth-first field order, each with every
    place it sits (the instance there: the scenario's default, or the class's own
    default for an item of a list or a dict)."""
    found: dict[type, _Section] = {}

    def visit(cls: type, path: str, instance: object, tagged: bool) -> None:
        section = found.setdefault(cls, _Section(cls))
        section.places.append(path)
        section.instances.append(instance)
        section.tagged.append(tagged)
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            sub = f"{path}.{f.name}" if path else f.name
            for inner, place, by_tag in _nested(hints[f.name], sub):
                held = getattr(instance, f.name) if place == sub else inner()
                visit(inner, place, held, by_tag)

    visit(root, "", root(), False)
    return list(found.values())


# --------------------------------------------------------------------------- source comments


def field_comments(cls: type) -> dict[str, str]:
    """Field name -> the comment written above it in ``cls``'s source, followed by
    the comment at the end of its line, if any.  A field with no comment of its own
    shares the comment of the field directly above it (``# Speed and acceleration.``
    above ``speed`` and ``acceleration``), unless one of the two holds configs and
    the other does not."""
    source = textwrap.dedent(inspect.getsource(cls))
    lines = source.splitlines()
    own_line: dict[int, str] = {}  # line number -> comment of a line holding only that
    trailing: dict[int, str] = {}  # line number -> comment after code
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            row, col = token.start
            text = token.string.lstrip("#").strip()
            (trailing if lines[row - 1][:col].strip() else own_line)[row] = text
    klass = next(node for node in ast.parse(source).body if isinstance(node, ast.ClassDef))
    out: dict[str, str] = {}
    hints = typing.get_type_hints(cls)
    previous = None  # (end line, holds configs, comment above) of the field just before
    for node in klass.body:
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
            previous = None
            continue
        above, row = [], node.lineno - 1
        while row in own_line:
            above.insert(0, own_line[row])
            row -= 1
        after = [trailing[r] for r in range(node.lineno, node.end_lineno + 1) if r in trailing]
        configs = any(_nested(hints[node.target.id], ""))
        comment = " ".join(above)
        if not above and not after and previous is not None and previous[:2] == (
                node.lineno - 1, configs):
            comment = previous[2]
        out[node.target.id] = " ".join(p for p in (comment, *after) if p)
        previous = (node.end_lineno, configs, comment)
    return out


# --------------------------------------------------------------------------- rendering


def _type_text(tp) -> str:
    if tp is type(None):
        return "None"
    if _is_union(tp):
        return " | ".join(_type_text(a) for a in _args(tp))
    origin = typing.get_origin(tp)
    if origin is not None:
        return f"{origin.__name__}[{', '.join(_type_text(a) for a in _args(tp))}]"
    return tp.__name__ if isinstance(tp, type) else str(tp)


def _has_float(tp) -> bool:
    return tp is float or any(_has_float(a) for a in _args(tp))


def _is_sequence(tp) -> bool:
    origin = typing.get_origin(tp)
    return origin in (list, tuple, dict) or (
        _is_union(tp) and any(_is_sequence(a) for a in _args(tp)))


def _yaml(value) -> str:
    """``value`` in YAML flow style (configs as the fields that differ from their
    class's defaults)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return (".inf" if value > 0 else "-.inf") if math.isinf(value) else repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        plain = re.fullmatch(r"[A-Za-z_][\w./:-]*", value) and value.lower() not in _YAML_WORDS
        return value if plain else json.dumps(value)
    if isinstance(value, list | tuple):
        if len(value) >= 4 and all(v == value[0] for v in value):
            return f"[{_yaml(value[0])}] × {len(value)}"
        return "[" + ", ".join(_yaml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_yaml(k)}: {_yaml(v)}" for k, v in value.items()) + "}"
    if dataclasses.is_dataclass(value):
        reference = type(value)()
        return "{" + ", ".join(
            f"{f.name}: {_yaml(getattr(value, f.name))}" for f in dataclasses.fields(value)
            if getattr(value, f.name) != getattr(reference, f.name)) + "}"
    return type(value).__name__


def _foreign_default(f: dataclasses.Field, tp) -> str:
    """The default of a field holding a foreign struct (Drake's configs): the keywords
    its default factory passes, read from the factory's source; the rest are the
    struct's own (so the text does not change with the Drake version)."""
    factory = f.default_factory
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(factory)))
        call = next(node.value for node in ast.walk(tree)
                    if isinstance(node, ast.Return) and isinstance(node.value, ast.Call))
        given = {k.arg: ast.literal_eval(k.value) for k in call.keywords}
    except (OSError, TypeError, StopIteration, ValueError):
        return f"`{_type_text(tp)}()`"
    return f"`{_yaml(given)}`, the rest {_type_text(tp)}'s own"


def _anchor(cls: type) -> str:
    return f"[{cls.__name__}](#{cls.__name__.lower()})"


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _value_text(value) -> str:
    """A default for the table: YAML, or for a non-empty list of configs their count
    and names."""
    if isinstance(value, list) and value and all(
            dataclasses.is_dataclass(v) for v in value):
        kinds = " / ".join(dict.fromkeys(_anchor(type(v)) for v in value))
        names = [getattr(v, "name", "") for v in value]
        named = ": " + ", ".join(f"`{n}`" for n in names) if all(names) else ""
        return f"{len(value)} × {kinds}{named}"
    return f"`{_yaml(value)}`"


def _default_cell(f: dataclasses.Field, tp, values: list, places: list[str]) -> str:
    if _is_config(tp):
        return _anchor(tp)
    if values and not all(_is_plain(v) for v in values):
        return _foreign_default(f, tp)
    texts: dict[str, list[str]] = {}
    for value, place in zip(values, places, strict=True):
        texts.setdefault(_value_text(value), []).append(place)
    if len(texts) == 1:
        text = next(iter(texts))
    else:
        text = "<br>".join(f"{t} at " + ", ".join(f"`{p}`" for p in at)
                           for t, at in texts.items())
    configs = list(dict.fromkeys(c for c, _, _ in _nested(tp, "")))
    if configs and not any(values):
        text += "; items: " + ", ".join(_anchor(c) for c in configs)
    return text


def _is_plain(value) -> bool:
    if isinstance(value, list | tuple):
        return all(_is_plain(v) for v in value)
    if isinstance(value, dict):
        return all(_is_plain(v) for v in value.values())
    return value is None or isinstance(value, bool | int | float | str) or (
        dataclasses.is_dataclass(value))


def _rule_cell(f: dataclasses.Field, tp) -> str:
    rule = rule_of(f)
    text = rule.text if rule is not None else "any number but NaN" if _has_float(tp) else ""
    if text and _is_sequence(tp):
        text = f"each: {text}"
    if rule is not None and _is_union(tp) and type(None) in _args(tp):
        text = f"null, or {text}"
    return text


def _path_cell(places: list[str], name: str) -> str:
    return "<br>".join(f"`{p}.{name}`" if p else f"`{name}`" for p in places)


def _markdown(rst: str) -> str:
    """Inline reStructuredText as Markdown: ``x`` and :role:`~a.b.x` -> `x`."""
    def role(match: re.Match) -> str:
        target = match.group(1)
        return f"`{target[1:].rsplit('.', 1)[-1] if target.startswith('~') else target}`"

    return re.sub(r":\w+:`([^`]+)`", role, rst).replace("``", "`")


def _summary(cls: type) -> str:
    doc = inspect.getdoc(cls) or ""
    return _markdown(" ".join(doc.split("\n\n")[0].split()))


def _section_text(section: _Section) -> list[str]:
    cls = section.cls
    hints = typing.get_type_hints(cls)
    comments = field_comments(cls)
    out = [f"## {cls.__name__}", "", _summary(cls), ""]
    if section.places != [""]:
        where = ", ".join(f"`{p}`" + (f" (YAML tag `!{cls.__name__}`)" if tagged else "")
                          for p, tagged in zip(section.places, section.tagged, strict=True))
        out += [f"At {where}.", ""]
    out += ["| Field | Type | Default | Rule | Description |",
            "| --- | --- | --- | --- | --- |"]
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        values = [getattr(i, f.name) for i in section.instances]
        row = [_path_cell(section.places, f.name), f"`{_type_text(tp)}`",
               _default_cell(f, tp, values, section.places), _rule_cell(f, tp),
               comments.get(f.name, "")]
        out.append("| " + " | ".join(_cell(c) for c in row) + " |")
    return [*out, ""]


def scenario_reference() -> str:
    """The text of ``docs/scenario_reference.md``."""
    sections = _sections()
    out = [
        "# Scenario reference",
        "",
        "<!-- Generated by `python -m drake_skin.scenario_reference > "
        "docs/scenario_reference.md`; do not edit. -->",
        "",
        "Every field of a scenario (`drake_skin.scenario.Scenario`) and of the configs it "
        "holds, read from the source: the dotted path, the type, the default (`Scenario()`), "
        "the rule `load_scenario` applies to every number of the field "
        "(`drake_skin.checks`) and the comment above the field.  A path's `[]` stands for "
        "every item of a list, `<key>` for every entry of a dict.  No number may be NaN, "
        "declared rule or not; `null` (None) is never checked.  Checks between fields "
        "(sizes, names, orderings such as `off_threshold <= on_threshold`) run after the "
        "rules; the descriptions name them.",
        "",
        "Sections: " + ", ".join(_anchor(s.cls) for s in sections) + ".",
        "",
    ]
    for section in sections:
        out += _section_text(section)
    return "\n".join(out)


def main() -> None:
    sys.stdout.write(scenario_reference())


if __name__ == "__main__":
    main()
