"""YAML for config and scenario files, refusing what PyYAML's safe loader lets through.

- A duplicate key is an error (PyYAML keeps the last silently: a safety limit typed twice would
  quietly lose one of them). Keys merged in with ``<<: *anchor`` may be overridden, as YAML intends.
- Aliases may be used (anchors keep configs short) but the document, with every alias expanded, may
  hold at most ``MAX_NODES`` nodes: a kilobyte "billion laughs" file would otherwise expand into
  gigabytes when validated or quoted in an error.
- Files larger than ``MAX_BYTES``, text that is not UTF-8 and documents nested too deeply are refused.
- ``1e-3`` and ``1e9`` are numbers, as in YAML 1.2 and as a user means them (PyYAML's YAML 1.1 reads
  them as strings, which the strict config would then refuse).
"""

from __future__ import annotations

import re
from typing import Any

import yaml
from yaml.nodes import MappingNode, Node, SequenceNode

from myod.untrusted import UntrustedInput, bounded_text

MAX_BYTES = 1 << 20
MAX_NODES = 100_000
_MERGE = "tag:yaml.org,2002:merge"


class YamlError(ValueError):
    """The text cannot be used as a config document; the message says where and why."""


class _StrictLoader(yaml.SafeLoader):
    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict:
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == _MERGE:
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                first = seen.get(key)
            except TypeError:  # an unhashable key: the base class reports it
                continue
            if first is not None:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r} (first on line {first + 1})", key_node.start_mark)
            seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep)


_StrictLoader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_StrictLoader.add_implicit_resolver("tag:yaml.org,2002:float",
                                    re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
                                    list("-+0123456789"))


def expanded_size(node: Node, limit: int = MAX_NODES) -> int:
    """Nodes in the document with every alias expanded (counted once per use), stopping past ``limit``."""
    sizes: dict[int, int] = {}

    def size(n: Node) -> int:
        known = sizes.get(id(n))
        if known is not None:
            return known
        sizes[id(n)] = limit + 1  # a node that contains itself expands forever
        if isinstance(n, SequenceNode):
            total = 1 + sum(size(child) for child in n.value)
        elif isinstance(n, MappingNode):
            total = 1 + sum(size(k) + size(v) for k, v in n.value)
        else:
            total = 1
        sizes[id(n)] = total = min(total, limit + 1)
        return total

    return size(node)


def load_yaml(raw: bytes | str) -> Any:
    """One YAML document as plain data (None if empty), or YamlError."""
    if isinstance(raw, bytes):
        try:
            raw = bounded_text(raw, MAX_BYTES)
        except UntrustedInput as exc:
            raise YamlError(f"{exc}: not a config file") from None
    loader = _StrictLoader(raw)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        if expanded_size(node) > MAX_NODES:
            raise YamlError(f"aliases expand to more than {MAX_NODES} values: refused (a config holds a few hundred)")
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        raise YamlError(f"not valid YAML: {exc}") from None
    except RecursionError:
        raise YamlError("nested too deeply to be a config") from None
    finally:
        loader.dispose()
