"""The schema text rosbag2 stores for a message type, built from installed interface files.

Imports no rclpy. One schema per type is named ``pkg/msg/Type`` with encoding ``ros2msg`` and
the text rosbag2's ``LocalMessageDefinitionSource`` builds: the ``.msg`` file followed by every
nested dependency once, depth-first pre-order, alphabetical within a level (``ros2idl`` from
the ``.idl`` files when there is no ``.msg``). The type hash (``RIHS01_...``) comes from the
same installed files.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import sys
from pathlib import Path
from typing import Sequence

__all__ = [
    'MessageDefinition',
    'MessageDefinitionSource',
    'parse_msg_dependencies',
]

_DELIMITER = '=' * 80 + '\n'
# rosbag2's MSG_FIELD_TYPE_REGEX: the type of every field line (comments cannot match, '#' is
# not in the class); applied to the whole text, not line by line, exactly like rosbag2.
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_IDL_INCLUDE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
# rosbag2's PRIMITIVE_TYPES (wstring, time and duration are not in rosbag2's list either).
_PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string'})
_ROS_NAME = r'[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_NAME = re.compile(rf'^({_ROS_NAME})/(?:({_ROS_NAME})/)?({_ROS_NAME})$')
_MAX_RECURSION_DEPTH = 50


def parse_msg_dependencies(text: str, package: str) -> list[str]:
    """Return the non-primitive field types of a ``.msg`` text as rosbag2 finds them.

    :param text: The ``.msg`` file content.
    :param package: Package of the message, used for bare type names (``Foo`` -> ``pkg/Foo``).
    :returns: Sorted, de-duplicated ``pkg/Type`` names (``std::set`` order in rosbag2).
    """
    dependencies = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVE_TYPES:
            continue
        dependencies.add(field_type if '/' in field_type else f'{package}/{field_type}')
    return sorted(dependencies)


@dataclasses.dataclass(frozen=True)
class MessageDefinition:
    """A schema as stored in MCAP: encoding (``ros2msg``, ``ros2idl`` or ``''``) and text."""

    encoding: str
    text: str


class MessageDefinitionSource:
    """Builds complete message definitions and type hashes from installed interface files.

    Mirrors rosbag2's ``LocalMessageDefinitionSource``: files are looked up as
    ``share/<pkg>/msg/<Type>.msg`` (falling back to ``.idl``), either below the given install
    prefixes or through the ament index (``AMENT_PREFIX_PATH``).
    """

    def __init__(self, prefixes: Sequence[str | os.PathLike[str]] | None = None) -> None:
        """Create a source.

        :param prefixes: Install prefixes to search, in order; ``None`` uses the ament index.
        """
        self._prefixes = None if prefixes is None else [Path(p) for p in prefixes]
        self._files: dict[tuple[str, str, str], str | None] = {}
        self._definitions: dict[str, MessageDefinition] = {}

    def _share_directory(self, package: str) -> Path | None:
        """Return ``share/<package>`` of the first prefix that has it, or ``None``.

        Without explicit prefixes the ament index is asked; when it cannot be searched
        (``AMENT_PREFIX_PATH`` unset, as the pip wheels leave it) this Python's own prefix is.
        """
        if self._prefixes is not None:
            for prefix in self._prefixes:
                candidate = prefix / 'share' / package
                if candidate.is_dir():
                    return candidate
            return None
        try:
            from ament_index_python.packages import (get_package_share_directory,
                                                     PackageNotFoundError)
            return Path(get_package_share_directory(package))
        except (ImportError, OSError):
            self._prefixes = [Path(sys.prefix)]
            return self._share_directory(package)
        except (PackageNotFoundError, ValueError, LookupError):
            return None

    def _read(self, package: str, namespace: str, name: str, extension: str) -> str | None:
        """Return the text of ``share/<package>/<namespace>/<name><extension>`` or ``None``."""
        key = (package, namespace, name + extension)
        if key not in self._files:
            share = self._share_directory(package)
            path = None if share is None else share / namespace / (name + extension)
            if path is not None and path.is_file():
                self._files[key] = path.read_text(encoding='utf-8')
            else:
                self._files[key] = None
        return self._files[key]

    @staticmethod
    def _split(type_name: str) -> tuple[str, str, str]:
        """Split ``pkg/Type`` or ``pkg/msg/Type`` into (package, namespace, name)."""
        match = _TYPE_NAME.match(type_name)
        if match is None:
            raise ValueError(f'not a ROS interface type name: {type_name!r}')
        package, namespace, name = match.groups()
        return package, namespace or 'msg', name

    def _full_text(self, root: str, extension: str) -> str:
        """Concatenate ``root`` and its dependencies as rosbag2 does; KeyError if a file lacks."""
        seen: set[str] = set()
        idl = extension == '.idl'

        def append_recursive(type_name: str, depth: int) -> str:
            if depth <= 0:
                raise RecursionError(f'definition of {root} nests too deeply')
            package, namespace, name = self._split(type_name)
            text = self._read(package, namespace, name, extension)
            if text is None:
                raise KeyError(type_name)
            if idl:
                dependencies = sorted(set(_IDL_INCLUDE.findall(text)))
            else:
                dependencies = parse_msg_dependencies(text, package)
            result = text
            for dependency in dependencies:
                if dependency not in seen:
                    seen.add(dependency)
                    kind = 'IDL' if idl else 'MSG'
                    result += '\n' + _DELIMITER + f'{kind}: {dependency}\n'
                    result += append_recursive(dependency, depth - 1)
            return result

        text = append_recursive(root, _MAX_RECURSION_DEPTH)
        return _DELIMITER + f'IDL: {root}\n' + text if idl else text

    def definition(self, type_name: str) -> MessageDefinition:
        """Return the complete definition of ``pkg/msg/Type``.

        ``.msg`` first, then ``.idl``; when neither is installed the encoding is ``''`` with an
        empty text (what readers accept; rosbag2's ``unknown`` is refused by rosbags).

        :param type_name: Full type name, e.g. ``sensor_msgs/msg/JointState``.
        """
        if type_name not in self._definitions:
            try:
                definition = MessageDefinition('ros2msg', self._full_text(type_name, '.msg'))
            except (KeyError, ValueError, RecursionError):
                try:
                    definition = MessageDefinition('ros2idl', self._full_text(type_name, '.idl'))
                except (KeyError, ValueError, RecursionError):
                    definition = MessageDefinition('', '')
            self._definitions[type_name] = definition
        return self._definitions[type_name]

    def type_hash(self, type_name: str) -> str:
        """Return the ``RIHS01_...`` hash from ``share/<pkg>/msg/<Type>.json``, or ``''``.

        :param type_name: Full type name, e.g. ``sensor_msgs/msg/JointState``.
        """
        try:
            package, namespace, name = self._split(type_name)
        except ValueError:
            return ''
        text = self._read(package, namespace, name, '.json')
        if text is None:
            return ''
        try:
            hashes = json.loads(text).get('type_hashes', [])
        except (ValueError, AttributeError):
            return ''
        full_name = f'{package}/{namespace}/{name}'
        for entry in hashes:
            if isinstance(entry, dict) and entry.get('type_name') == full_name:
                return str(entry.get('hash_string', ''))
        return ''
