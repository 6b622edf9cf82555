"""Write rosbag2-compatible bag directories (``metadata.yaml`` + ``<name>_0.mcap``).

Layout as ``ros2 bag record -s mcap`` (Jazzy, bagfile version 9) writes it: MCAP profile
``ros2``, message encoding ``cdr``, schema encoding ``ros2msg``, channel metadata
``offered_qos_profiles`` (YAML string) and ``topic_type_hash``, a metadata record ``rosbag2``
(``serialized_metadata``, ``ROS_DISTRO``), zstd-compressed chunks. The writer never touches the
message bytes: what ``write()`` gets is what the file holds.

Chunks are closed when they hold ``chunk_size`` bytes or span ``chunk_period_s`` of log time,
and the file is flushed to the OS after every chunk, so a killed process loses at most the chunk
in progress (see ``srrc_ros.bag.reader.recover``).
"""

import os

import mcap
from mcap.writer import CompressionType, Writer
import yaml

from srrc_ros.bag import schemas

BAGFILE_VERSION = 9
ROS_DISTRO = 'jazzy'
# Per-message overhead of an MCAP message record and its index entry, bytes (approximate).
MESSAGE_OVERHEAD_BYTES = 31 + 16


def package_version():
    """Return the ``srrc_ros`` version string (the package's ``__version__``)."""
    try:
        from srrc_ros import __version__
        return __version__
    except ImportError:
        return 'unknown'


def metadata_yaml(info):
    """Dump a ``rosbag2_bagfile_information`` mapping as ``metadata.yaml`` text."""
    return yaml.safe_dump({'rosbag2_bagfile_information': info}, default_flow_style=False,
                          sort_keys=False)


class BagWriter:
    """Write one rosbag2 bag directory holding a single MCAP file.

    :param directory: bag directory to create (must not exist or be empty).
    :param name: base name of the MCAP file (default: the directory's name) -> ``<name>_0.mcap``.
    :param chunk_size: uncompressed chunk size at which a chunk is closed, bytes.
    :param chunk_period_s: longest log-time span of one chunk, s (0 disables).
    :param compression: ``'zstd'`` (default), ``'lz4'`` or ``''``.
    :param library: MCAP header library string.
    """

    def __init__(self, directory, *, name=None, chunk_size=1024 * 1024, chunk_period_s=1.0,
                 compression='zstd', library=None):
        self.directory = os.path.abspath(os.fspath(directory))
        if os.path.exists(self.directory) and os.listdir(self.directory):
            raise FileExistsError(f'bag directory is not empty: {self.directory}')
        os.makedirs(self.directory, exist_ok=True)
        base = name or os.path.basename(self.directory.rstrip(os.sep)) or 'bag'
        self.file_name = f'{base}_0.mcap'
        self.path = os.path.join(self.directory, self.file_name)
        self.chunk_size = int(chunk_size)
        self.chunk_period_ns = int(chunk_period_s * 1e9)
        self.compression = compression
        self._stream = open(self.path, 'wb')
        comp = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                '': CompressionType.NONE}[compression]
        # The mcap writer's own chunk limit is a backstop; this class closes chunks itself.
        self._mcap = Writer(self._stream, chunk_size=4 * self.chunk_size, compression=comp)
        self._mcap.start(
            profile='ros2',
            library=library or f'srrc_ros {package_version()}; mcap-python {mcap.__version__}')
        self._schemas = {}
        self._topics = {}
        self._pending_bytes = 0
        self._chunk_start_ns = None
        self.start_ns = None
        self.end_ns = None
        self.message_count = 0
        self.closed = False

    def add_topic(self, topic, type_name, qos_profiles=None, type_hash=None,
                  serialization_format='cdr', definition=None):
        """Register ``topic`` of ``type_name`` (``pkg/msg/Type``); returns the channel id.

        :param qos_profiles: offered QoS profiles (rclpy ``QoSProfile`` or rosbag2 dicts);
            default: the suite's reliable keep_last(1000).
        :param type_hash: RIHS01 string; default: looked up from the installed interface.
        :param definition: schema text; default: assembled from the installed ``.msg`` files.
        """
        if topic in self._topics:
            return self._topics[topic]['channel_id']
        type_name = schemas.full_type_name(type_name)
        if type_name not in self._schemas:
            text = definition if definition is not None else schemas.msg_definition(type_name)
            self._schemas[type_name] = self._mcap.register_schema(
                name=type_name, encoding='ros2msg', data=text.encode('utf-8'))
        if qos_profiles is None:
            qos_profiles = [schemas.default_qos_dict()]
        qos_dicts = [schemas.qos_to_dict(q) for q in qos_profiles]
        if type_hash is None:
            type_hash = schemas.type_hash(type_name)
        channel_id = self._mcap.register_channel(
            topic=topic, message_encoding=serialization_format,
            schema_id=self._schemas[type_name],
            metadata={'offered_qos_profiles': schemas.qos_yaml(qos_dicts),
                      'topic_type_hash': type_hash})
        self._topics[topic] = {
            'channel_id': channel_id, 'type': type_name, 'qos': qos_dicts, 'hash': type_hash,
            'serialization_format': serialization_format, 'count': 0}
        return channel_id

    def has_topic(self, topic):
        """Return whether ``topic`` is registered."""
        return topic in self._topics

    def write(self, topic, data, log_time_ns, publish_time_ns=None, sequence=0):
        """Append one serialized message (``bytes``) on a registered ``topic``.

        :param log_time_ns: receive time, ns since the epoch of the recording clock.
        :param publish_time_ns: send time, ns (default: ``log_time_ns``).
        """
        entry = self._topics[topic]
        log_time_ns = int(log_time_ns)
        publish_time_ns = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        self._mcap.add_message(channel_id=entry['channel_id'], log_time=log_time_ns,
                               data=bytes(data), publish_time=publish_time_ns,
                               sequence=int(sequence) & 0xFFFFFFFF)
        entry['count'] += 1
        self.message_count += 1
        if self.start_ns is None or log_time_ns < self.start_ns:
            self.start_ns = log_time_ns
        if self.end_ns is None or log_time_ns > self.end_ns:
            self.end_ns = log_time_ns
        if self._chunk_start_ns is None:
            self._chunk_start_ns = log_time_ns
        self._pending_bytes += len(data) + MESSAGE_OVERHEAD_BYTES
        if (self._pending_bytes >= self.chunk_size or (
                self.chunk_period_ns > 0
                and log_time_ns - self._chunk_start_ns >= self.chunk_period_ns)):
            self.flush()

    def flush(self):
        """Close the chunk in progress and hand everything written so far to the OS."""
        self._mcap.flush()
        self._pending_bytes = 0
        self._chunk_start_ns = None

    def add_metadata(self, name, data):
        """Write an MCAP metadata record ``name`` holding a ``dict[str, str]``."""
        self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self._stream.flush()

    @property
    def topics(self):
        """Registered topics: ``{topic: {'type', 'count', 'qos', 'hash', ...}}``."""
        return self._topics

    def bag_info(self):
        """Return the ``rosbag2_bagfile_information`` mapping for what was written so far."""
        start = self.start_ns or 0
        duration = (self.end_ns - self.start_ns) if self.start_ns is not None else 0
        return {
            'version': BAGFILE_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': self.message_count,
            'topics_with_message_count': [
                {'topic_metadata': {
                    'name': topic, 'type': entry['type'],
                    'serialization_format': entry['serialization_format'],
                    'offered_qos_profiles': entry['qos'],
                    'type_description_hash': entry['hash']},
                 'message_count': entry['count']}
                for topic, entry in self._topics.items()],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [self.file_name],
            'files': [{'path': self.file_name,
                       'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration},
                       'message_count': self.message_count}],
            'custom_data': None,
            'ros_distro': ROS_DISTRO,
        }

    def close(self):
        """Write the ``rosbag2`` record, the MCAP summary and ``metadata.yaml``; idempotent."""
        if self.closed:
            return
        self.closed = True
        info = self.bag_info()
        serialized = yaml.safe_dump(info, default_flow_style=False, sort_keys=False).strip()
        self._mcap.add_metadata('rosbag2', {'serialized_metadata': serialized,
                                            'ROS_DISTRO': ROS_DISTRO})
        self._mcap.finish()
        self._stream.close()
        tmp = os.path.join(self.directory, 'metadata.yaml.tmp')
        with open(tmp, 'w', encoding='utf-8') as stream:
            stream.write(metadata_yaml(info))
        os.replace(tmp, os.path.join(self.directory, 'metadata.yaml'))

    def __enter__(self):
        """Return self."""
        return self

    def __exit__(self, *exc):
        """Close the bag."""
        self.close()
