"""Message schemas and type hashes for MCAP channels, assembled as rosbag2 does.

The ``ros2msg`` schema text follows ``rosbag2_storage_mcap``'s message definition cache: the
root ``.msg`` text first, then for every dependency (recursive, deduplicated, in sorted order of
the names as written in the parent ``.msg``) a newline, a line of 80 ``=``, a line
``MSG: <name>`` and the dependency's ``.msg`` text. Files are found as
``<share of pkg>/msg/<Type>.msg`` through ``ament_index_python``; when ``AMENT_PREFIX_PATH`` is
unset (a bare venv), the prefix of the Python interpreter and of the message package's module
are searched too.
"""

import functools
import json
import os
import re
import sys

import yaml

DELIMITER = '=' * 80
MSG_FIELD_TYPE_RE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
TYPE_NAME_RE = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/((?:msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$')
PRIMITIVE_TYPES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'))

# rmw's "infinite" duration as rosbag2 writes it (INT64_MAX ns split into sec / nsec).
INFINITE_SEC = 9223372036
INFINITE_NSEC = 854775807


def split_type_name(type_name) -> tuple:
    """Split ``pkg/msg/Type`` or ``pkg/Type`` into ``(pkg, namespace, Type)``."""
    match = TYPE_NAME_RE.match(type_name)
    if match is None:
        raise ValueError(f'type name not understood: {type_name!r}')
    namespace = (match.group(2) or 'msg/').rstrip('/')
    return match.group(1), namespace, match.group(3)


def full_type_name(type_name) -> str:
    """Return the canonical ``pkg/msg/Type`` form of ``type_name``."""
    pkg, namespace, name = split_type_name(type_name)
    return f'{pkg}/{namespace}/{name}'


def _share_candidates(pkg):
    """Yield candidate share directories of ``pkg`` (first that exists wins)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        yield get_package_share_directory(pkg)
    except Exception:  # noqa: B902 - PackageNotFoundError or unset AMENT_PREFIX_PATH
        pass
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            yield os.path.join(prefix, 'share', pkg)
    yield os.path.join(sys.prefix, 'share', pkg)
    try:
        import importlib.util
        spec = importlib.util.find_spec(pkg)
        if spec is not None and spec.origin:
            # <prefix>/lib/pythonX.Y/site-packages/<pkg>/__init__.py -> <prefix>/share/<pkg>
            site = os.path.dirname(os.path.dirname(spec.origin))
            yield os.path.join(site, '..', '..', '..', 'share', pkg)
    except (ImportError, ValueError):
        pass


@functools.lru_cache(maxsize=None)
def interface_file(type_name, extension='.msg') -> str:
    """Return the path of the interface file of ``type_name`` (e.g. ``.msg`` or ``.json``)."""
    pkg, namespace, name = split_type_name(type_name)
    for share in _share_candidates(pkg):
        path = os.path.join(share, namespace, name + extension)
        if os.path.isfile(path):
            return os.path.normpath(path)
    raise FileNotFoundError(f'no {extension} file found for {type_name}')


@functools.lru_cache(maxsize=None)
def msg_text(type_name) -> str:
    """Return the raw ``.msg`` file text of ``type_name``."""
    with open(interface_file(type_name), encoding='utf-8') as stream:
        return stream.read()


def msg_dependencies(text, package) -> list:
    """Return the sorted set of non-primitive field type names in a ``.msg`` text.

    Bare names (``Foo``) are qualified with ``package`` (``package/Foo``); qualified names are
    kept as written, as rosbag2 does.
    """
    deps = set()
    for match in MSG_FIELD_TYPE_RE.finditer(text):
        field_type = match.group(1)
        if field_type in PRIMITIVE_TYPES:
            continue
        deps.add(field_type if '/' in field_type else f'{package}/{field_type}')
    return sorted(deps)


@functools.lru_cache(maxsize=None)
def msg_definition(type_name) -> str:
    """Assemble the complete ``ros2msg`` schema text of ``type_name`` (e.g. sensor_msgs/msg/X).

    :returns: the text, UTF-8 ``str``; encode it for the MCAP schema record.
    """
    seen = set()

    def append(name, depth):
        if depth <= 0:
            raise RecursionError(f'maximum depth resolving {type_name}')
        text = msg_text(name)
        result = text
        for dep in msg_dependencies(text, split_type_name(name)[0]):
            if dep not in seen:
                seen.add(dep)
                result += '\n' + DELIMITER + '\nMSG: ' + dep + '\n' + append(dep, depth - 1)
        return result

    return append(type_name, 50)


@functools.lru_cache(maxsize=None)
def type_hash(type_name) -> str:
    """Return the RIHS01 type hash string of ``type_name`` ('' if unknown).

    Read from ``share/<pkg>/msg/<Type>.json`` (``type_hashes``), which is what rosidl generated
    and what the rmw reports as ``topic_type_hash``.
    """
    canonical = full_type_name(type_name)
    try:
        path = interface_file(canonical, '.json')
    except FileNotFoundError:
        return ''
    with open(path, encoding='utf-8') as stream:
        data = json.load(stream)
    for entry in data.get('type_hashes', []):
        if entry.get('type_name') == canonical:
            return entry.get('hash_string', '')
    return ''


def import_message_class(type_name) -> type:
    """Import and return the Python message class of ``pkg/msg/Type``."""
    import importlib
    pkg, namespace, name = split_type_name(type_name)
    module = importlib.import_module(f'{pkg}.{namespace}')
    return getattr(module, name)


def _duration_dict(value):
    """Convert an rclpy Duration / ns int / (sec, nsec) into rosbag2's ``{sec, nsec}``."""
    if value is None:
        return {'sec': 0, 'nsec': 0}
    if hasattr(value, 'nanoseconds'):
        value = value.nanoseconds
    if isinstance(value, dict):
        return {'sec': int(value['sec']), 'nsec': int(value['nsec'])}
    ns = int(value)
    if ns >= 2 ** 63 - 1:
        return {'sec': INFINITE_SEC, 'nsec': INFINITE_NSEC}
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


_HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
_RELIABILITY = {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
                4: 'best_available'}
_DURABILITY = {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
               4: 'best_available'}
_LIVELINESS = {0: 'system_default', 1: 'automatic', 3: 'manual_by_topic', 4: 'unknown',
               5: 'best_available'}


def _enum_name(value, table):
    if isinstance(value, str):
        return value
    return table.get(int(value), 'unknown')


def qos_to_dict(qos) -> dict:
    """Convert an rclpy ``QoSProfile`` (or a dict) to rosbag2 v9's QoS mapping (string enums)."""
    if isinstance(qos, dict):
        return dict(qos)
    return {
        'history': _enum_name(qos.history, _HISTORY),
        'depth': int(qos.depth),
        'reliability': _enum_name(qos.reliability, _RELIABILITY),
        'durability': _enum_name(qos.durability, _DURABILITY),
        'deadline': _duration_dict(qos.deadline),
        'lifespan': _duration_dict(qos.lifespan),
        'liveliness': _enum_name(qos.liveliness, _LIVELINESS),
        'liveliness_lease_duration': _duration_dict(qos.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


def default_qos_dict(depth=1000) -> dict:
    """Return the QoS this suite's 1 kHz topics use: reliable, volatile, keep_last ``depth``."""
    return {
        'history': 'keep_last', 'depth': int(depth), 'reliability': 'reliable',
        'durability': 'volatile', 'deadline': {'sec': 0, 'nsec': 0},
        'lifespan': {'sec': 0, 'nsec': 0}, 'liveliness': 'automatic',
        'liveliness_lease_duration': {'sec': 0, 'nsec': 0},
        'avoid_ros_namespace_conventions': False,
    }


def qos_yaml(profiles) -> str:
    """Serialize a list of QoS profiles as the ``offered_qos_profiles`` channel-metadata string."""
    dicts = [qos_to_dict(q) for q in profiles]
    if not dicts:
        return ''
    return yaml.safe_dump(dicts, default_flow_style=False, sort_keys=False).strip()
