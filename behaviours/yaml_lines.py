"""YAML as the behaviour loader reads it: every mapping and sequence remembers its lines.

:class:`LineLoader` is PyYAML's safe loader (it builds plain data only, never objects) with three
changes: mappings and sequences carry the 1-based line of each key and item, so a problem is
reported as ``file:line``; a duplicate key is recorded as a problem instead of hiding the first
one; booleans are YAML 1.2's (only ``true``/``false``), so ``on:`` and a language ``no`` stay
text, and a key that is a boolean (a YAML 1.1 tool wrote ``on:`` back as ``true:``) is recorded as
a problem saying how to fix it.
"""
from __future__ import annotations

import re
from typing import Any

import yaml


class LineMap(dict):
    """A mapping that remembers its own line and the line of each key."""

    line = 0
    key_lines: dict[Any, int]


class LineSeq(list):
    """A sequence that remembers its own line and each item's line."""

    line = 0
    item_lines: list[int]


class LineLoader(yaml.SafeLoader):
    """SafeLoader keeping 1-based line numbers and reporting duplicate keys instead of hiding them."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self.problems: list[tuple[int, str]] = []


def _construct_map(loader: LineLoader, node: yaml.MappingNode) -> LineMap:
    loader.flatten_mapping(node)
    result = LineMap()
    result.line, result.key_lines = node.start_mark.line + 1, {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        line = key_node.start_mark.line + 1
        if isinstance(key, bool):
            word = str(key).lower()
            loader.problems.append((line, f"key '{key_node.value}' is the boolean {word}, not a name: a YAML 1.1 "
                                            f"tool (PyYAML, many editors) reads an unquoted on:, off:, yes: or no: "
                                            f"as a boolean and writes it back as {word}:; quote the name, "
                                            f"e.g. \"on\":"))
            continue
        if key in result:
            loader.problems.append((line, f"duplicate key '{key}' (first at line {result.key_lines[key]})"))
            continue
        result[key] = loader.construct_object(value_node, deep=True)
        result.key_lines[key] = line
    return result


def _construct_seq(loader: LineLoader, node: yaml.SequenceNode) -> LineSeq:
    result = LineSeq(loader.construct_object(child, deep=True) for child in node.value)
    result.line, result.item_lines = node.start_mark.line + 1, [c.start_mark.line + 1 for c in node.value]
    return result


_BOOL_TAG = "tag:yaml.org,2002:bool"
# YAML 1.2 booleans: only true/false, so the key "on:" and a language "no" stay text.
LineLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag != _BOOL_TAG]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}
LineLoader.add_implicit_resolver(_BOOL_TAG, re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF"))
LineLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_map)
LineLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_SEQUENCE_TAG, _construct_seq)



def line_of(container: Any, key: Any, default: int) -> int:
    if isinstance(container, LineMap):
        return container.key_lines.get(key, container.line)
    if isinstance(container, LineSeq) and isinstance(key, int) and key < len(container.item_lines):
        return container.item_lines[key]
    return default
