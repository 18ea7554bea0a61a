"""Test processes discover ROS peers on localhost only, exactly as the nodes they start do.

Set before any test makes a ROS context (Fast DDS reads its profile at the first participant),
so watchers, injectors and `ros2` verbs in this process join the test's graph on loopback.

The suite runs on pytest-xdist workers (scripts/test.sh: ``-n``, ``--dist loadgroup``): each
worker is a process of its own, so it holds its own ROS_DOMAIN_ID
(ros2_lite.api.domain.unique_domain_id). A module whose tests share a costly module-scoped
fixture (a line, a PLC, a closed-loop run) marks itself ``xdist_group``, so that one worker
builds it once (with the pytest requirements.txt pins: tests/test_suite_sharing.py). The
long tests are handed out first (:func:`pytest_collection_modifyitems`), so that no worker
starts one when the others are nearly done.
"""
import pytest

from ros2_lite.api.ament import join_localhost_graph

join_localhost_graph()


def _cost(item) -> int:
    """The order in which tests are handed out: real-time lines, then the other slow tests,
    then the rest (a stable sort keeps each module's own order)."""
    if item.get_closest_marker('realtime'):
        return 0
    return 1 if item.get_closest_marker('slow') else 2


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(items):
    items.sort(key=_cost)
