"""The one YAML reader of scenario input: bounded, strict, and every refusal one line.

:func:`read_yaml_file` and :func:`parse_yaml` refuse, as a
:class:`~mjformation.core.errors.ScenarioError`:

- a file larger than :data:`MAX_FILE_BYTES`, or one that cannot be read (permissions, a folder);
- text that is not UTF-8 (binary, latin-1, UTF-16; a UTF-8 byte-order mark is accepted);
- YAML tags beyond the plain data types (``!!python/...``): PyYAML's safe loader;
- nesting deeper than :data:`MAX_DEPTH` levels, checked while the document is composed, so
  no recursion limit is ever reached;
- a document whose aliases expand to more than :data:`MAX_NODES` nodes (a "billion laughs"
  alias bomb), or refer to themselves: the expanded size is counted on the composed node
  graph, each node once, before anything is constructed;
- a key given twice in one mapping (YAML's "last one wins" would hide a mistake); the
  merge key ``<<`` still works, and a key of the mapping itself overrides a merged one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from mjformation.core.errors import ScenarioError
from mjformation.core.validation import key_path

#: largest scenario (or campaign) file read [bytes]
MAX_FILE_BYTES = 2 * 2**20
#: deepest nesting of mappings and lists
MAX_DEPTH = 40
#: most nodes of the document with every alias expanded
MAX_NODES = 200_000

_MERGE = "tag:yaml.org,2002:merge"


# libyaml's parser when PyYAML has it (fast on big files; it composes without recursion),
# else the pure-Python one; both with PyYAML's safe constructor and resolver.
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _BoundedLoader(_SAFE_LOADER):  # type: ignore[misc, valid-type]
    """The safe loader, refusing nesting deeper than MAX_DEPTH while it composes (the
    pure-Python composer recurses; libyaml's does not, and the graph check bounds it)."""

    def __init__(self, stream: str, file: str):
        super().__init__(stream)
        self._file = file
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                mark = self.peek_event().start_mark
                raise ScenarioError(f"nesting deeper than {MAX_DEPTH} levels at line "
                                    f"{mark.line + 1}", self._file)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def _check_graph(root: yaml.Node, file: str, key: str | None) -> None:
    """Refuse duplicate keys, self-referencing aliases and an expanded size over MAX_NODES
    (counted with each distinct node's size computed once)."""
    sizes: dict[int, int] = {}
    active: set[int] = set()

    def size(node: yaml.Node, path: str | None, depth: int) -> int:
        nid = id(node)
        if nid in sizes:
            return sizes[nid]
        if nid in active:
            raise ScenarioError("an alias refers to the node that contains it", file, path)
        if depth > MAX_DEPTH:
            raise ScenarioError(f"nesting deeper than {MAX_DEPTH} levels", file, path)
        total = 1
        active.add(nid)
        if isinstance(node, yaml.MappingNode):
            seen: set[tuple[str, str]] = set()
            for k, v in node.value:
                if isinstance(k, yaml.ScalarNode) and k.tag != _MERGE:
                    if (k.tag, k.value) in seen:
                        raise ScenarioError(f"duplicate key (line {k.start_mark.line + 1}; "
                                            "each key may appear once)", file,
                                            key_path(path, k.value))
                    seen.add((k.tag, k.value))
                part = k.value if isinstance(k, yaml.ScalarNode) else "?"
                total += size(k, path, depth + 1) + size(v, key_path(path, part), depth + 1)
                if total > MAX_NODES:
                    break
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                total += size(v, key_path(path, i), depth + 1)
                if total > MAX_NODES:
                    break
        active.discard(nid)
        if total > MAX_NODES:
            raise ScenarioError(f"the document expands to more than {MAX_NODES} values "
                                "(aliases included)", file, path)
        sizes[nid] = total
        return total

    size(root, key, 0)


def parse_yaml(text: str, file: str, key: str | None = None) -> Any:
    """The data of one YAML document ``text`` (None if empty), read within the limits of
    this module; ``key``: where the text goes (an override's key path), for errors."""
    loader = None
    try:
        loader = _BoundedLoader(text, file)
        root = loader.get_single_node()
        if root is None:
            return None
        _check_graph(root, file, key)
        return loader.construct_document(root)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ScenarioError(f"invalid YAML{where}: {problem}", file, key) from None
    except (ValueError, OverflowError) as exc:  # an integer of more digits than Python reads
        raise ScenarioError(f"invalid YAML: {exc}", file, key) from None
    finally:
        if loader is not None:
            loader.dispose()


def read_text(path: Path) -> str:
    """The UTF-8 text of ``path``, at most MAX_FILE_BYTES, else a one-line ScenarioError."""
    file = str(path)
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:  # PermissionError, IsADirectoryError, ...
        raise ScenarioError(f"cannot read the file: {exc.strerror or exc}", file) from None
    if len(data) > MAX_FILE_BYTES:
        raise ScenarioError(f"file larger than {MAX_FILE_BYTES // 2**20} MiB", file)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        kind = ("UTF-16" if data[:2] in (b"\xff\xfe", b"\xfe\xff") else
                "binary" if b"\0" in data else "not UTF-8")
        raise ScenarioError(f"not UTF-8 text ({kind}: byte 0x{data[exc.start]:02x} at offset "
                            f"{exc.start}); save the file as UTF-8", file) from None


def read_yaml_file(path: str | Path) -> Any:
    """The data of the YAML file ``path`` (see the module docstring for what is refused)."""
    path = Path(path)
    return parse_yaml(read_text(path), str(path))
