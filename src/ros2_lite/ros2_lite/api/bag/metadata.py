"""``metadata.yaml``: topics, spans, files, written atomically."""
import os

from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import dump_qos_v9
import yaml
from .common import BAG_FORMAT_VERSION, ROS_DISTRO, _NO_TIME


def _qos_text(profiles: list[Qos]) -> str:
    """QoS profiles as the YAML text that storage files hold (the metadata's list, dumped)."""
    return yaml.safe_dump(dump_qos_v9(profiles), default_flow_style=False,
                          sort_keys=False).strip()


def _topic_metadata(topic: str, msgtype: str, serialization_format: str, profiles: list[Qos],
                    type_hash: str) -> dict:
    return {'name': topic, 'type': msgtype, 'serialization_format': serialization_format,
            'offered_qos_profiles': dump_qos_v9(profiles), 'type_description_hash': type_hash}


def _topic_key(topic_metadata: dict) -> tuple:
    """Topics that agree in all of these are one entry of the metadata (also across files)."""
    return (topic_metadata['name'], topic_metadata['type'],
            topic_metadata['serialization_format'],
            yaml.safe_dump(topic_metadata['offered_qos_profiles']),
            topic_metadata['type_description_hash'])


class _Span:
    """How many messages, from when to when, and how many per topic key."""

    def __init__(self):
        self.count, self.start, self.end = 0, _NO_TIME, 0
        self.per_topic: dict[tuple, int] = {}

    def add(self, key: tuple, count: int, start: int, end: int):
        self.per_topic[key] = self.per_topic.get(key, 0) + count
        if count:
            self.count += count
            self.start, self.end = min(self.start, start), max(self.end, end)

    def merge(self, other: '_Span'):
        for key, count in other.per_topic.items():
            self.per_topic[key] = self.per_topic.get(key, 0) + count
        if other.count:  # an empty span's times are placeholders
            self.count += other.count
            self.start, self.end = min(self.start, other.start), max(self.end, other.end)

    def time_fields(self) -> dict:
        return {'starting_time': {'nanoseconds_since_epoch': self.start},
                'duration': {'nanoseconds': self.end - self.start if self.count else 0}}

    def file_entry(self, name: str) -> dict:
        return {'path': name, **self.time_fields(), 'message_count': self.count}


def _bag_metadata(storage_id: str, files: list[dict], span: _Span, topics: dict) -> dict:
    """The ``rosbag2_bagfile_information`` mapping, as rosbags (and rosbag2) write it."""
    times = span.time_fields()
    return {
        'version': BAG_FORMAT_VERSION,
        'storage_identifier': storage_id,
        'relative_file_paths': [entry['path'] for entry in files],
        'duration': times['duration'],
        'starting_time': times['starting_time'],
        'message_count': span.count,
        'topics_with_message_count': [
            {'topic_metadata': metadata, 'message_count': span.per_topic.get(key, 0)}
            for key, metadata in topics.items()],
        'compression_format': '',
        'compression_mode': '',
        'files': files,
        'custom_data': None,
        'ros_distro': ROS_DISTRO,
    }


def _metadata_text(information: dict, key: str | None = 'rosbag2_bagfile_information') -> str:
    """YAML of the metadata file, or with ``key=None`` of the mapping that sqlite3 files hold."""
    return yaml.safe_dump(information if key is None else {key: information},
                          default_flow_style=False, sort_keys=False)


def _write_metadata(path: str, information: dict):
    """Replace ``metadata.yaml`` at once: a reader sees the old file or the new, never half."""
    target = os.path.join(path, 'metadata.yaml')
    temporary = target + '.tmp'
    with open(temporary, 'w', encoding='utf-8') as metadata_file:
        metadata_file.write(_metadata_text(information))
    os.replace(temporary, target)
