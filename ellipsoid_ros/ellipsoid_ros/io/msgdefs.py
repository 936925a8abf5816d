"""Message definition text as rosbag2 stores it in an MCAP schema (encoding ``ros2msg``).

rosbag2's ``LocalMessageDefinitionSource`` (Jazzy) concatenates the raw ``.msg``
file of the top-level type with the raw files of its dependencies. Dependencies are
found with a regular expression over the field types, deduplicated over the whole
tree, taken in sorted order and expanded depth first; each one is introduced by a
newline, a line of 80 ``=`` and ``MSG: <pkg>/<Type>`` (the type as spelled in the
field, without ``/msg/``). This module reproduces that from the ``.msg`` files the
installed packages ship under ``<prefix>/share/<pkg>/msg/`` (no rclpy needed).
"""

from __future__ import annotations

import os
import re
import sys
from collections.abc import Iterable, Sequence
from functools import lru_cache
from pathlib import Path

from ..core.errors import RecordingError

__all__ = ["definition_text", "find_msg_file", "message_dependencies", "search_prefixes"]

#: ``pkg/Type`` or ``pkg/msg/Type``, as rosbag2's PACKAGE_TYPENAME_REGEX.
_TYPENAME = re.compile(r"^([a-zA-Z0-9_]+)/(?:msg/)?([a-zA-Z0-9_]+)$")
#: Field types in a ``.msg`` ("foo_msgs/Bar" in "foo_msgs/Bar[] bar"), as rosbag2's MSG_FIELD_TYPE_REGEX.
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset(
    {
        "bool",
        "byte",
        "char",
        "float32",
        "float64",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "string",
        "wstring",
        "time",
        "duration",
    }
)
_SEPARATOR = "=" * 80


def search_prefixes() -> list[Path]:
    """Install prefixes to search for ``share/<pkg>/msg``: ``AMENT_PREFIX_PATH``, then Python's prefix."""
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for extra in (sys.prefix, sys.base_prefix):
        if Path(extra) not in prefixes:
            prefixes.append(Path(extra))
    return prefixes


def _split_type(type_name: str) -> tuple[str, str]:
    match = _TYPENAME.match(type_name)
    if match is None:
        raise RecordingError(f"message type {type_name!r} is not of the form pkg/msg/Type")
    return match.group(1), match.group(2)


def find_msg_file(type_name: str, prefixes: Sequence[Path] | None = None) -> Path:
    """The ``.msg`` file of ``pkg/msg/Type`` (or ``pkg/Type``) under the first prefix that has it.

    Raises
    ------
    RecordingError
        If the type name cannot be parsed or no prefix ships its ``.msg`` file.
    """
    package, name = _split_type(type_name)
    for prefix in search_prefixes() if prefixes is None else prefixes:
        candidate = prefix / "share" / package / "msg" / f"{name}.msg"
        if candidate.is_file():
            return candidate
    raise RecordingError(f"no .msg definition found for {type_name} (searched share/{package}/msg)")


def message_dependencies(text: str, package: str) -> list[str]:
    """The non-primitive field types of a ``.msg`` text, ``pkg/Type``, sorted and unique.

    A type without a package is taken from ``package`` (the package of the file).
    """
    found: set[str] = set()
    for match in _FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        found.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(found)


@lru_cache(maxsize=256)
def _read_msg(type_name: str, prefixes: tuple[Path, ...]) -> str:
    return find_msg_file(type_name, prefixes).read_text(encoding="utf-8")


def definition_text(type_name: str, prefixes: Iterable[Path] | None = None) -> str:
    """The full ``ros2msg`` definition of ``type_name`` (``pkg/msg/Type``) with its dependencies.

    Parameters
    ----------
    type_name : str
        The topic type, e.g. ``geometry_msgs/msg/PoseWithCovarianceStamped``.
    prefixes : iterable of Path, optional
        Install prefixes to search; default :func:`search_prefixes`.

    Returns
    -------
    str
        The text rosbag2 would write as the schema data.
    """
    search = tuple(search_prefixes() if prefixes is None else prefixes)
    seen: set[str] = set()

    def expand(name: str, depth: int) -> str:
        if depth <= 0:
            raise RecordingError(f"maximum recursion depth reached resolving the definition of {type_name}")
        text = _read_msg(name, search)
        package, _ = _split_type(name)
        result = text
        for dependency in message_dependencies(text, package):
            if dependency not in seen:
                seen.add(dependency)
                result += f"\n{_SEPARATOR}\nMSG: {dependency}\n" + expand(dependency, depth - 1)
        return result

    return expand(type_name, 50)
