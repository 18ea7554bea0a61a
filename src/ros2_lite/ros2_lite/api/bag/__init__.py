"""rosbag2 bags: QoS conversion, a writer that survives its process, repair, readers, info.

Bags are genuine rosbag2 directories: ``metadata.yaml`` and storage files ``<name>_<N>.mcap`` or
``<name>_<N>.db3`` (rosbag2's split naming), format version 9 as written by Jazzy's rosbag2 (QoS
profiles as a YAML list with policy names). Messages are stored as the CDR bytes received from
the middleware, and their type definitions as rosbag2 stores them, from the installed interface
files (see :mod:`ros2_lite.api.interfaces`). Readers are rosbags'.

A recorder may die at any moment (SIGKILL, a crash), so :class:`BagWriter` holds a message in
memory for at most ``max_cache_duration`` seconds. Each flush leaves storage that is complete
on its own: an MCAP file gets one more chunk and a new summary and footer (see
:class:`.mcap._McapFile`), an sqlite3 file a commit. ``metadata.yaml`` is then replaced
(atomically) by one that covers exactly what is on disk, so a dead recorder leaves a readable
bag that lacks only its last ``max_cache_duration`` seconds. :func:`reindex` (``ros2 bag
reindex``) rebuilds ``metadata.yaml`` from the storage files and repairs an MCAP file cut off
in the middle of a write; a writer with ``append=True`` adds new split files to an existing
bag, under one ``metadata.yaml``.

The package's modules, one concern each: :mod:`.common` (format constants, names),
:mod:`.qos` (profiles to and from the metadata), :mod:`.mcap` and :mod:`.sqlite` (the storage
files), :mod:`.metadata`, :mod:`.directory` (storage files and the lock), :mod:`.writer`,
:mod:`.repair` (reindex) and :mod:`.info` (readers and ``ros2 bag info``).
"""
from .common import (_EXTENSIONS, BAG_FORMAT_VERSION, DEFAULT_MAX_CACHE_DURATION_S,
                     DEFAULT_STORAGE_ID, default_bag_name, ROS_DISTRO, STORAGE_IDS)
from .info import bag_size, format_bag_info, open_reader, read_metadata, select_topics
from .qos import qos_from_rosbags, qos_to_rosbags
from .repair import reindex
from .writer import add_topic, BagWriter, open_writer

__all__ = ['_EXTENSIONS', 'BAG_FORMAT_VERSION', 'DEFAULT_MAX_CACHE_DURATION_S',
           'DEFAULT_STORAGE_ID', 'default_bag_name', 'ROS_DISTRO', 'STORAGE_IDS', 'bag_size',
           'format_bag_info', 'open_reader', 'read_metadata', 'select_topics',
           'qos_from_rosbags', 'qos_to_rosbags', 'reindex', 'add_topic', 'BagWriter',
           'open_writer']
