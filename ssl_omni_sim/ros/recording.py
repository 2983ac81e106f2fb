"""
Recording of ROS 2 topics to an MCAP file that the standard ROS 2 tools open.

Messages are written as they came off the wire (CDR, ``ros2`` profile), each channel with the
full ``ros2msg`` definition of its type, dependencies included, read from the message
packages' installed ``.msg`` files: through the ament index on a ROS 2 installation, or in
``<prefix>/share`` where the PyPI wheels put them.
"""

import os
import re
import sys
from typing import Dict, List

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError

#: Separates the definitions of dependent types, as rosbag2 and the MCAP ros2msg profile do.
SEPARATOR = '=' * 80
_PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
               'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}
_FIELD = re.compile(r'^\s*([A-Za-z0-9_/]+)(?:<=\d+)?(?:\[[^\]]*\])?\s+[A-Za-z0-9_]+(?:\s|$)')


def _share_directory(package: str) -> str:
    try:
        return get_package_share_directory(package)
    except (OSError, PackageNotFoundError):  # no ament index: the wheels' own prefix
        return os.path.join(sys.prefix, 'share', package)


def _definition_text(package: str, name: str) -> str:
    path = os.path.join(_share_directory(package), 'msg', name + '.msg')
    try:
        with open(path, encoding='utf-8') as stream:
            return stream.read()
    except OSError:
        raise ValueError(f'no message definition for {package}/msg/{name} at {path}') from None


def _dependencies(package: str, text: str) -> List[str]:
    found = []
    for line in text.splitlines():
        line = line.split('#', 1)[0]
        if not line.strip() or '=' in line.split()[1 if len(line.split()) > 1 else 0]:
            continue
        match = _FIELD.match(line)
        if match is None:
            continue
        field_type = re.sub(r'<=\d+$', '', match.group(1))
        if field_type in _PRIMITIVES:
            continue
        if '/' not in field_type:
            field_type = f'{package}/{field_type}'
        found.append(field_type.replace('/msg/', '/'))
    return found


def message_definition(type_name: str) -> str:
    """
    Return the full ``ros2msg`` definition of ``type_name`` (``pkg/msg/Type``).

    The type's own text comes first, then each type it uses, once, as
    ``MSG: pkg/Type`` sections separated by a line of 80 '='.
    """
    package, _, name = type_name.replace('/msg/', '/').partition('/')
    root = _definition_text(package, name)
    sections, seen = [], {f'{package}/{name}'}
    pending = _dependencies(package, root)
    while pending:
        dependency = pending.pop(0)
        if dependency in seen:
            continue
        seen.add(dependency)
        dep_package, _, dep_name = dependency.partition('/')
        text = _definition_text(dep_package, dep_name)
        sections.append(f'{SEPARATOR}\nMSG: {dependency}\n{text}')
        pending.extend(_dependencies(dep_package, text))
    return '\n'.join([root] + sections)


def type_name_of(message_class) -> str:
    """Return ``pkg/msg/Type`` of a generated ROS 2 message class."""
    module = message_class.__module__.split('.')
    return f'{module[0]}/msg/{message_class.__name__}'


class McapRecorder:
    """Writes serialized messages of a few topics to one MCAP file."""

    def __init__(self, path: str, topics: Dict[str, type]):
        # Imported here: only --record needs the mcap package.
        from mcap.writer import Writer
        self._stream = open(path, 'wb')
        self._writer = Writer(self._stream)
        self._writer.start(profile='ros2', library='ssl_omni_control')
        self._channels: Dict[str, int] = {}
        self._sequence: Dict[str, int] = {}
        schemas: Dict[str, int] = {}
        for topic, message_class in topics.items():
            type_name = type_name_of(message_class)
            if type_name not in schemas:
                schemas[type_name] = self._writer.register_schema(
                    name=type_name, encoding='ros2msg',
                    data=message_definition(type_name).encode('utf-8'))
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding='cdr', schema_id=schemas[type_name])
            self._sequence[topic] = 0
        self.counts: Dict[str, int] = {topic: 0 for topic in topics}

    def write(self, topic: str, data: bytes, time_ns: int) -> None:
        """Write one serialized message of ``topic`` at ``time_ns`` [ns]."""
        self._sequence[topic] += 1
        self.counts[topic] += 1
        self._writer.add_message(channel_id=self._channels[topic], log_time=time_ns,
                                 data=data, publish_time=time_ns,
                                 sequence=self._sequence[topic])

    def close(self) -> None:
        """Finish the file (summary and index)."""
        self._writer.finish()
        self._stream.close()
