"""Scenario files as YAML: the node tree turned into plain data and the line of every field.

pydantic checks plain data, and a YAML file's errors must name their line, so
the reader keeps the line of each key and value (``Lines``) beside the data.
What only the node tree shows is checked here: keys given twice (PyYAML would
silently keep the last), keys that are not names, values YAML cannot read
safely, and syntax errors, which are restated with the field they fall in.
"""

from __future__ import annotations

from typing import Any, NoReturn, Union

import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

Loc = tuple[Union[int, str], ...]
Lines = dict[Loc, tuple[int, int]]  # where in the data -> (line of its key, line of its value), 1-based


class YamlError(ValueError):
    """A problem the YAML layer found: ``line``, field ``path`` and message."""

    def __init__(self, line: int, path: str, message: str) -> None:
        super().__init__(f"{line}: {path}: {message}")
        self.line, self.path, self.message = line, path, message


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def show(path: str) -> str:
    return path or "(top level)"


def path_of(loc: Loc) -> str:
    out = ""
    for part in loc:
        out = out + f"[{part}]" if isinstance(part, int) else _join(out, part)
    return out


def compose(text: str) -> Node | None:
    """The document's node tree; PyYAML's own errors are restated with the field they fall in."""
    try:
        return yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark else 1
        # a second document starts after the first has ended: no field is open there
        path = path_at(text, mark.index) if mark and "another document" not in (exc.problem or "") else ""
        raise YamlError(line, show(path), _syntax_message(exc)) from None
    except yaml.reader.ReaderError as exc:
        line = text.count("\n", 0, exc.position) + 1
        blanked = text[: exc.position] + " " + text[exc.position + 1:]
        raise YamlError(line, show(path_at(blanked, exc.position)), f"expected printable text, got the control "
                        f"character {chr(exc.character)!r}") from None


def _syntax_message(exc: yaml.MarkedYAMLError) -> str:
    problem, context = exc.problem or "", exc.context or ""
    if "'\\t'" in problem:
        return "expected spaces for indentation, got a tab (YAML does not allow tabs there)"
    if "another document" in problem:
        return "expected one YAML document, got a second one ('---')"
    where = ""
    if context and exc.context_mark is not None and exc.problem_mark is not None \
            and exc.context_mark.line != exc.problem_mark.line:
        where = f" ({context}, opened at line {exc.context_mark.line + 1})"
    elif context:
        where = f" ({context})"
    return f"expected valid YAML: {problem}{where}"


class _Frame:
    """Where the event walk is inside one mapping or sequence."""

    def __init__(self, is_map: bool) -> None:
        self.is_map = is_map
        self.key: str | None = None
        self.awaiting_key = True
        self.index = -1


def path_at(text: str, index: int) -> str:
    """The field path at character ``index``, from the parser's events before it.

    A syntax error has no node to ask, but the events up to the error still say
    which field the reader was in, and that is what a user needs to find it.
    """
    frames: list[_Frame] = []

    def begin() -> None:
        if frames and not frames[-1].is_map:
            frames[-1].index += 1

    def end(scalar: str | None) -> None:
        if frames and frames[-1].is_map:
            top = frames[-1]
            if top.awaiting_key:
                top.key, top.awaiting_key = (scalar if scalar is not None else "?"), False
            else:
                top.awaiting_key = True

    try:
        for ev in yaml.parse(text, Loader=yaml.SafeLoader):
            if ev.start_mark.index >= index:
                break
            if isinstance(ev, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
                begin()
                frames.append(_Frame(isinstance(ev, yaml.MappingStartEvent)))
            elif isinstance(ev, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                frames.pop()
                end(None)
            elif isinstance(ev, (yaml.ScalarEvent, yaml.AliasEvent)):
                begin()
                if ev.end_mark.index >= index:  # the problem is in (or right after) this value
                    break
                end(ev.value if isinstance(ev, yaml.ScalarEvent) else None)
    except yaml.YAMLError:
        pass
    path = ""
    for f in frames:
        if f.is_map and not f.awaiting_key and f.key is not None:
            path = _join(path, f.key)
        elif not f.is_map and f.index >= 0:
            path += f"[{f.index}]"
    return path


class _Data:
    """One file's node tree as plain data and the lines of its fields."""

    def __init__(self) -> None:
        self.lines: Lines = {}
        self._constructor = yaml.constructor.SafeConstructor()

    def fail(self, node: Node, loc: Loc, message: str) -> NoReturn:
        raise YamlError(node.start_mark.line + 1, show(path_of(loc)), message)

    def scalar(self, node: Node, loc: Loc) -> Any:
        try:
            return self._constructor.construct_object(node, deep=True)
        except yaml.YAMLError as exc:
            problem = getattr(exc, "problem", None) or str(exc)
            self.fail(node, loc, f"expected a plain value, got one YAML cannot read safely ({problem})")

    def of(self, node: Node, loc: Loc) -> Any:
        if isinstance(node, SequenceNode):
            out_list = []
            for i, item in enumerate(node.value):
                self.lines[loc + (i,)] = (item.start_mark.line + 1, item.start_mark.line + 1)
                out_list.append(self.of(item, loc + (i,)))
            return out_list
        if not isinstance(node, MappingNode):
            return self.scalar(node, loc)
        out: dict[str, Any] = {}
        for key_node, value_node in node.value:
            if not isinstance(key_node, ScalarNode):
                got = "a mapping" if isinstance(key_node, MappingNode) else "a list"
                self.fail(key_node, loc, f"expected a field name, got {got}")
            key = str(key_node.value)
            if key in out:
                first = self.lines[loc + (key,)][0]
                self.fail(key_node, loc + (key,), f"expected each key once, got it again (first at line {first})")
            self.lines[loc + (key,)] = (key_node.start_mark.line + 1, value_node.start_mark.line + 1)
            out[key] = self.of(value_node, loc + (key,))
        return out


def to_data(root: Node) -> tuple[Any, Lines]:
    """The document as plain data (what ``yaml.safe_load`` gives) and the lines of its fields."""
    d = _Data()
    d.lines[()] = (root.start_mark.line + 1, root.start_mark.line + 1)
    return d.of(root, ()), d.lines
