"""Reading a bag: the topics to record, readers, metadata and ``ros2 bag info``."""
from datetime import datetime
import os
import re

from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden
from rosbags.rosbag2 import Reader
from rosbags.rosbag2 import ReaderError
import yaml


def select_topics(names_and_types, *, topics=(), all_topics=False, regex=None,
                  exclude_regex=None, include_hidden=False):
    """Return the ``(name, types)`` pairs that ``ros2 bag record`` should record.

    Topics named explicitly are always selected; ``all_topics`` and ``regex`` add the others,
    hidden ones only with ``include_hidden``; ``exclude_regex`` removes from the latter two.
    """
    selected = []
    for name, types in names_and_types:
        if name in topics:
            selected.append((name, types))
            continue
        if topic_or_service_is_hidden(name) and not include_hidden:
            continue
        wanted = all_topics or (regex is not None and re.search(regex, name))
        if wanted and not (exclude_regex is not None and re.search(exclude_regex, name)):
            selected.append((name, types))
    return selected


def open_reader(path: str) -> Reader:
    """Open the bag at ``path`` for reading.

    :raises ValueError: one line saying why the bag cannot be opened.
    """
    if not os.path.exists(path):
        raise ValueError(f"Bag '{path}' does not exist")
    try:
        reader = Reader(path)
        reader.open()
    except (ReaderError, OSError) as error:
        raise ValueError(f"Cannot open bag '{path}': {error}") from None
    return reader


def read_metadata(path: str) -> dict:
    """Return the ``rosbag2_bagfile_information`` mapping of a bag's ``metadata.yaml``.

    :raises ValueError: when the bag or its metadata is missing or malformed.
    """
    metadata_path = os.path.join(path, 'metadata.yaml')
    if not os.path.isdir(path):
        raise ValueError(f"Bag '{path}' does not exist")
    if not os.path.isfile(metadata_path):
        raise ValueError(f"Bag '{path}' has no metadata.yaml (`ros2 bag reindex {path}` "
                         'rebuilds it)')
    try:
        with open(metadata_path, encoding='utf-8') as metadata_file:
            information = yaml.safe_load(metadata_file)['rosbag2_bagfile_information']
    except (yaml.YAMLError, KeyError, TypeError) as error:
        raise ValueError(f"Malformed metadata in bag '{path}': {error}") from None
    return information


def bag_size(path: str) -> int:
    """Return the total size in bytes of the files in the bag directory."""
    return sum(entry.stat().st_size for entry in os.scandir(path) if entry.is_file())


def _format_seconds(nanoseconds: int) -> str:
    milliseconds = nanoseconds // 10**6
    return f'{milliseconds // 1000}.{milliseconds % 1000:03d}'


def _format_time_point(nanoseconds: int) -> str:
    # rosbag2 prints local time: "Mon dd YYYY HH:MM:SS.mmm (seconds.mmm)"
    moment = datetime.fromtimestamp(nanoseconds // 10**9)
    return (f"{moment.strftime('%b %e %Y %H:%M:%S')}.{nanoseconds // 10**6 % 1000:03d} "
            f'({_format_seconds(nanoseconds)})')


def _format_size(size: float) -> str:
    units = ('B', 'KiB', 'MiB', 'GiB', 'TiB')
    index = 0
    while size >= 1024 and index < len(units) - 1:
        size /= 1024
        index += 1
    return f'{size:.0f} {units[index]}' if index == 0 else f'{size:.1f} {units[index]}'


def format_bag_info(information: dict, size_bytes: int) -> str:
    """Return the text of ``ros2 bag info`` (rosbag2's format_bag_meta_data) for metadata."""
    indent = ' ' * 19  # the longest label, "Topic information: ", sets the column
    start = information['starting_time']['nanoseconds_since_epoch']
    duration = information['duration']['nanoseconds']
    if information['message_count'] == 0:
        start = duration = 0  # an empty bag has no start; rosbags stores the max. timestamp
    files = information.get('relative_file_paths') or ['']
    topics = [
        'Topic: {name} | Type: {type} | Count: {count} | Serialization Format: {fmt}'.format(
            name=t['topic_metadata']['name'], type=t['topic_metadata']['type'],
            count=t['message_count'], fmt=t['topic_metadata']['serialization_format'])
        for t in information.get('topics_with_message_count', [])
    ] or ['']
    lines = [
        '',
        'Files:             ' + f'\n{indent}'.join(files),
        'Bag size:          ' + _format_size(size_bytes),
        'Storage id:        ' + information['storage_identifier'],
        'ROS Distro:        ' + (information.get('ros_distro') or 'unknown'),
        'Duration:          ' + _format_seconds(duration) + 's',
        'Start:             ' + _format_time_point(start),
        'End:               ' + _format_time_point(start + duration),
        'Messages:          ' + str(information['message_count']),
        'Topic information: ' + f'\n{indent}'.join(topics),
    ]
    return '\n'.join(lines)
