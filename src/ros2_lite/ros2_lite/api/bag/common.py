"""Constants of the bag format, and the names and hashes every part of a bag uses."""
from datetime import datetime

from rosbags.typesys import get_types_from_idl
from rosbags.typesys import get_types_from_msg
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores


BAG_FORMAT_VERSION = 9
STORAGE_IDS = ('mcap', 'sqlite3')
DEFAULT_STORAGE_ID = 'mcap'
_EXTENSIONS = {'mcap': '.mcap', 'sqlite3': '.db3'}
# A received message reaches the disk within this many seconds. Each MCAP flush rewrites the
# file's summary (which grows by ~200 bytes per flush), so a flush per message would be slow; a
# few seconds bound the loss and keep that cost small.
DEFAULT_MAX_CACHE_DURATION_S = 2.0
# Written by rosbags before this writer existed; kept so that all bags here say the same.
ROS_DISTRO = 'rosbags'
_NO_TIME = 2**63 - 1  # rosbags' (and so these bags') starting time of an empty bag


def default_bag_name(now: datetime | None = None) -> str:
    """Return rosbag2's default output name, ``rosbag2_YYYY_MM_DD-HH_MM_SS``."""
    return (now or datetime.now()).strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


def _definition_hash(encoding: str, text: str, type_name: str) -> str:
    """Compute the RIHS01 hash from a definition when no ``.json`` file provides it."""
    if encoding == 'ros2msg':
        types = get_types_from_msg(text, type_name)
    else:
        types = {}
        for section in text.split('=' * 80 + '\n')[1:]:
            types.update(get_types_from_idl(section.split('\n', 1)[1]))
    store = get_typestore(Stores.EMPTY)
    store.register(types)
    return store.hash_rihs01(type_name)
