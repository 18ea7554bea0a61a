"""QoS of the contract's topics as rclpy profiles (the names are in tank_msgs_py.contract)."""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from tank_msgs_py import contract

#: Samples a stream keeps: a reliable writer drops what a slow reader has not acknowledged
#: once its history is full, and a recorder must never lose a sample (1000 samples is
#: seconds of lag even in lockstep at full speed).
STREAM_DEPTH = 1000


def qos_profile(name: str) -> QoSProfile:
    """QoS of a contract profile name (see contract.py's conventions)."""
    depth = {contract.LATCHED: 1, contract.STREAM: STREAM_DEPTH,
             contract.LATCHED_STREAM: STREAM_DEPTH, contract.CLOCK_QOS: STREAM_DEPTH}[name]
    durability = (DurabilityPolicy.TRANSIENT_LOCAL
                  if name in (contract.LATCHED, contract.LATCHED_STREAM)
                  else DurabilityPolicy.VOLATILE)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE, durability=durability)


def topic_qos(topic_name: str) -> QoSProfile:
    """QoS of a topic of the contract (tank demand topics match their pattern)."""
    return qos_profile(contract.find_topic(topic_name).qos)
