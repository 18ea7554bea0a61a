"""The line's executor (tank_msgs_py.line_executor) runs what rclpy's SingleThreadedExecutor
runs: every message to every subscription in order, timers, guard conditions triggered from
another thread, entities made or destroyed while it spins, and a clean stop.

Truth: rclpy's own executor, on the same nodes and the same script in the same test.
"""
import threading
import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor, TimeoutException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros2_lite.api.domain import unique_domain_id
from std_msgs.msg import Float64MultiArray

from tank_msgs_py.line_executor import LineExecutor

DEADLINE_S = 20.0
QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
EXECUTORS = {'rclpy': SingleThreadedExecutor, 'line': LineExecutor}


@pytest.fixture
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=unique_domain_id())
    yield ctx
    rclpy.try_shutdown(context=ctx)


class Graph:
    """Three nodes: a talker on topics a and b, two listeners; a 1 ms timer on one of them."""

    def __init__(self, ctx, executor_class):
        self.nodes = [Node(name, context=ctx) for name in ('talker', 'one', 'two')]
        self.got = []
        talker = self.nodes[0]
        self.pubs = {t: talker.create_publisher(Float64MultiArray, t, QOS) for t in 'ab'}
        for node in self.nodes[1:]:
            for topic in 'ab':
                node.create_subscription(Float64MultiArray, topic, self._listener(node, topic),
                                         QOS)
        self.ticks = 0
        self.nodes[1].create_timer(0.001, self._tick)
        self.executor = executor_class(context=ctx)
        for node in self.nodes:
            self.executor.add_node(node)

    def _listener(self, node, topic):
        return lambda msg: self.got.append((node.get_name(), topic, msg.data[0]))

    def _tick(self):
        self.ticks += 1

    def spin_until(self, predicate, timeout_sec=None):
        """Spin until ``predicate``; timeout_sec as spin_once takes it (None: the line's own,
        the timer wakes it; the coordinator's: 0.02 s, and 0 to take what is ready)."""
        end = time.monotonic() + DEADLINE_S
        while not predicate():
            assert time.monotonic() < end, f'not within {DEADLINE_S} s: {self.got[-5:]}'
            self.executor.spin_once(timeout_sec=timeout_sec)

    def matched(self):
        return all(p.get_subscription_count() == 2 for p in self.pubs.values())

    def close(self):
        self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()


def per_subscription(got):
    out = {}
    for node, topic, value in got:
        out.setdefault((node, topic), []).append(value)
    return out


@pytest.mark.parametrize('timeout_sec', [None, 0.0, 0.02])
@pytest.mark.parametrize('name', sorted(EXECUTORS))
def test_every_message_reaches_every_subscription_in_order(context, name, timeout_sec):
    graph = Graph(context, EXECUTORS[name])
    try:
        graph.spin_until(graph.matched, timeout_sec)
        for k in range(60):
            graph.pubs['ab'[k % 2]].publish(Float64MultiArray(data=[float(k)]))
        graph.spin_until(lambda: len(graph.got) == 120, timeout_sec)
        expected = {(node, topic): [float(k) for k in range(60) if 'ab'[k % 2] == topic]
                    for node in ('one', 'two') for topic in 'ab'}
        assert per_subscription(graph.got) == expected
        ticks = graph.ticks
        graph.spin_until(lambda: graph.ticks >= ticks + 3, timeout_sec)   # the timer runs on
    finally:
        graph.close()


@pytest.mark.parametrize('timeout_sec', [0.0, 0.02])
def test_a_wait_with_a_timeout_keeps_the_wait_set_and_times_out_when_idle(context, timeout_sec):
    """A timeout in seconds is the line executor's own loop (the coordinator spins so): the
    wait set made once is the one every later wait uses, and a wait with nothing ready ends
    in rclpy's TimeoutException, as rclpy's executor's does."""
    node = Node('idle', context=context)
    got = []
    sub = node.create_subscription(Float64MultiArray, 'c', lambda msg: got.append(1), QOS)
    node.create_subscription(Float64MultiArray, 'c', lambda msg: got.append(2), QOS)
    pub = node.create_publisher(Float64MultiArray, 'c', QOS)
    executors = {name: cls(context=context) for name, cls in EXECUTORS.items()}
    try:
        for name, executor in executors.items():
            executor.add_node(node)
            with pytest.raises(TimeoutException):
                executor.wait_for_ready_callbacks(timeout_sec=timeout_sec)
            executor.remove_node(node)
        line = executors['line']
        line.add_node(node)
        with pytest.raises(TimeoutException):
            line.wait_for_ready_callbacks(timeout_sec=timeout_sec)
        kept = line._kept
        assert kept is not None and sub.handle.pointer in kept.by_pointer['subscription']
        for _ in range(5):
            line.spin_once(timeout_sec=timeout_sec)
            assert line._kept is kept, 'a wait with a timeout made a new wait set'
        assert got == []
        # A batch of two (both subscriptions ready) left after its first callback: the next
        # call has other arguments, so rclpy drops the batch (the coordinator's spin_once
        # then its drain with timeout 0). The rest comes at the next wait, on the same set.
        end = time.monotonic() + DEADLINE_S
        while pub.get_subscription_count() < 2:
            assert time.monotonic() < end, 'the subscriptions never matched'
            line.spin_once(timeout_sec=timeout_sec)
        for k in range(3):
            pub.publish(Float64MultiArray(data=[float(k)]))
            while len(got) < 2 * (k + 1):
                assert time.monotonic() < end, f'not within {DEADLINE_S} s: {got}'
                line.spin_once(timeout_sec=0.02)
                try:
                    handler, _entity, _node = line.wait_for_ready_callbacks(timeout_sec=0.0)
                    handler()
                except TimeoutException:
                    pass
        assert sorted(got) == [1, 1, 1, 2, 2, 2]
        assert line._kept is kept, 'a dropped batch made a new wait set'
    finally:
        for executor in executors.values():
            executor.shutdown()
        node.destroy_node()


def test_a_guard_condition_triggered_from_another_thread_runs_its_callback(context):
    graph = Graph(context, LineExecutor)
    try:
        calls = []
        guard = graph.nodes[2].create_guard_condition(lambda: calls.append(1))
        for expected in (1, 2, 3):
            threading.Thread(target=guard.trigger).start()
            graph.spin_until(lambda: len(calls) == expected)
    finally:
        graph.close()


def test_entities_made_and_destroyed_while_spinning_are_waited_on_as_they_are(context):
    graph = Graph(context, LineExecutor)
    try:
        graph.spin_until(graph.matched)
        late = []
        sub = graph.nodes[2].create_subscription(
            Float64MultiArray, 'a', lambda msg: late.append(msg.data[0]), QOS)
        graph.spin_until(lambda: graph.pubs['a'].get_subscription_count() == 3)
        graph.pubs['a'].publish(Float64MultiArray(data=[1.0]))
        graph.spin_until(lambda: late == [1.0] and len(graph.got) == 2)
        graph.nodes[2].destroy_subscription(sub)
        graph.pubs['a'].publish(Float64MultiArray(data=[2.0]))
        graph.spin_until(lambda: len(graph.got) == 4)
        assert late == [1.0], 'a destroyed subscription still got a message'
    finally:
        graph.close()


def test_entities_and_nodes_made_in_another_thread_while_spinning_are_waited_on(context):
    # The line's executor looks for new entities only after a wake-up (rclpy's node wakes
    # its executor when it makes one; add_node changes the nodes): made in another thread
    # while the executor spins, they must still be found.
    graph = Graph(context, LineExecutor)
    extra = Node('three', context=context)
    try:
        graph.spin_until(graph.matched)
        ticks = graph.ticks
        graph.spin_until(lambda: graph.ticks > ticks)     # the wait set is made and kept
        late = []
        made = threading.Event()

        def make():
            graph.nodes[2].create_subscription(
                Float64MultiArray, 'a', lambda msg: late.append(('two', msg.data[0])), QOS)
            extra.create_subscription(
                Float64MultiArray, 'b', lambda msg: late.append(('three', msg.data[0])), QOS)
            graph.executor.add_node(extra)
            made.set()

        maker = threading.Thread(target=make)
        maker.start()
        graph.spin_until(lambda: made.is_set() and graph.pubs['a'].get_subscription_count() == 3
                         and graph.pubs['b'].get_subscription_count() == 3)
        maker.join()
        graph.pubs['a'].publish(Float64MultiArray(data=[1.0]))
        graph.pubs['b'].publish(Float64MultiArray(data=[2.0]))
        graph.spin_until(lambda: sorted(late) == [('three', 2.0), ('two', 1.0)])
    finally:
        graph.close()
        extra.destroy_node()


class Refused(RuntimeError):
    """A callback's error (as tank_msgs_py.ros_main.NodeExit is)."""


@pytest.mark.parametrize('name', sorted(EXECUTORS))
@pytest.mark.parametrize('where', ['timer', 'subscription'])
def test_an_error_in_a_callback_comes_out_of_spin_once(context, name, where):
    graph = Graph(context, EXECUTORS[name])
    try:
        def refuse(*_args):
            raise Refused(where)
        if where == 'timer':
            graph.nodes[2].create_timer(0.001, refuse)
        else:
            graph.nodes[2].create_subscription(Float64MultiArray, 'a', refuse, QOS)
            graph.spin_until(lambda: graph.pubs['a'].get_subscription_count() == 3)
            graph.pubs['a'].publish(Float64MultiArray(data=[1.0]))
        with pytest.raises(Refused, match=where):
            graph.spin_until(lambda: False)
    finally:
        graph.close()


@pytest.mark.parametrize('name', sorted(EXECUTORS))
def test_an_async_callback_awaits_what_a_plain_one_completes(context, name):
    """A plain callback runs at once (the line executor: without rclpy's Task); an async one
    goes through rclpy's Task, which holds its callback group while it awaits a future: a
    plain callback of that group waits, one of another group runs and completes the future,
    and the async one then resumes."""
    from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
    from rclpy.task import Future
    graph = Graph(context, EXECUTORS[name])
    try:
        waiting, got = Future(), []

        async def on_c(msg):
            got.append(('c', msg.data[0], await waiting))

        def on_d(msg):
            got.append(('d', msg.data[0]))
            waiting.set_result(msg.data[0] * 10.0)
        held, free = MutuallyExclusiveCallbackGroup(), MutuallyExclusiveCallbackGroup()
        node = graph.nodes[2]
        node.create_subscription(Float64MultiArray, 'c', on_c, QOS, callback_group=held)
        node.create_subscription(Float64MultiArray, 'e', lambda msg: got.append(('e',)), QOS,
                                 callback_group=held)
        node.create_subscription(Float64MultiArray, 'd', on_d, QOS, callback_group=free)
        pubs = {t: graph.nodes[0].create_publisher(Float64MultiArray, t, QOS) for t in 'ced'}
        graph.spin_until(lambda: all(p.get_subscription_count() == 1 for p in pubs.values()))
        pubs['c'].publish(Float64MultiArray(data=[1.0]))
        graph.spin_until(lambda: bool(graph.executor._tasks))   # its Task is pending
        pubs['e'].publish(Float64MultiArray(data=[0.0]))
        ticks = graph.ticks
        graph.spin_until(lambda: graph.ticks >= ticks + 5)
        assert got == [], 'a callback of a group held by a pending Task ran'
        pubs['d'].publish(Float64MultiArray(data=[2.0]))
        graph.spin_until(lambda: len(got) == 3)
        assert got == [('d', 2.0), ('c', 1.0, 20.0), ('e',)]
        if name == 'line':
            # Plain callbacks (the timer's, the listeners') make no rclpy handler and Task,
            # once the batch that rclpy's loop began while the Task was pending has run out
            # (a tick a batch: two ticks end it).
            ticks = graph.ticks
            graph.spin_until(lambda: graph.ticks >= ticks + 2)
            made = []
            make = graph.executor._make_handler
            graph.executor._make_handler = lambda *a: made.append(a[0]) or make(*a)
            ticks = graph.ticks
            pubs['e'].publish(Float64MultiArray(data=[0.0]))
            graph.spin_until(lambda: graph.ticks >= ticks + 3 and len(got) == 4)
            assert made == []
    finally:
        graph.close()


class Relay:
    """``HOPS`` nodes in a chain, each republishing what it hears on the next topic (as a
    lockstep sample passes from station to station), and a 1 ms timer that starts it."""

    HOPS = 8

    def __init__(self, ctx, executor_class):
        self.nodes = [Node(f'hop_{k}', context=ctx) for k in range(self.HOPS + 1)]
        self.pubs = [node.create_publisher(Float64MultiArray, f'hop_{k}', QOS)
                     for k, node in enumerate(self.nodes[:-1])]
        self.heard = []
        for k, node in enumerate(self.nodes[1:], start=1):
            node.create_subscription(Float64MultiArray, f'hop_{k - 1}', self._relay(k), QOS)
        self.executor = executor_class(context=ctx)
        for node in self.nodes:
            self.executor.add_node(node)

    def _relay(self, k):
        def on_message(msg):
            self.heard.append((k, msg.data[0]))
            if k < self.HOPS:
                self.pubs[k].publish(msg)
        return on_message


@pytest.mark.parametrize('name', sorted(EXECUTORS))
def test_a_message_published_to_a_node_of_the_same_executor_is_taken_without_a_wait(
        context, name):
    """A chain of 8 hops through nodes of one executor: every hop heard, in order, as rclpy's
    executor hears them. rclpy waits once per hop; the line executor takes each hop's message
    from the next node's subscription at once (Fast DDS has handed it over within publish),
    so the whole chain costs one wait. And it leaves the publishers as rclpy made them when
    its wait set goes."""
    relay = Relay(context, EXECUTORS[name])
    executor = relay.executor
    try:
        end = time.monotonic() + DEADLINE_S
        while not all(p.get_subscription_count() == 1 for p in relay.pubs):
            assert time.monotonic() < end, 'the chain never matched'
            executor.spin_once(timeout_sec=0.01)
        waits = []
        if name == 'line':
            executor.spin_once(timeout_sec=0.0)         # the wait set is made
            kept = executor._kept
            wait = kept.wait
            kept.wait = lambda timeout: waits.append(timeout) or wait(timeout)
        else:
            wait = executor._wait_for_ready_callbacks
            executor._wait_for_ready_callbacks = \
                lambda *a, **k: waits.append(1) or wait(*a, **k)
        for value in (1.0, 2.0):
            waits.clear()
            relay.pubs[0].publish(Float64MultiArray(data=[value]))
            start = len(relay.heard)
            while len(relay.heard) < start + Relay.HOPS:
                assert time.monotonic() < end, f'not within {DEADLINE_S} s: {relay.heard}'
                executor.spin_once(timeout_sec=1.0)
            assert relay.heard[start:] == [(k, value) for k in range(1, Relay.HOPS + 1)]
            if name == 'line':
                assert len(waits) <= 1, f"{len(waits)} waits for a chain of {Relay.HOPS} hops"
            else:
                assert len(waits) >= Relay.HOPS, waits
        if name == 'line':
            assert all(type(p.publish).__name__ == '_Noted' for p in relay.pubs)
            executor.shutdown()
            assert all('publish' not in vars(p) for p in relay.pubs), 'a publisher kept a hook'
    finally:
        executor.shutdown()
        for node in relay.nodes:
            node.destroy_node()


def test_nodes_that_answer_each_other_for_ever_do_not_starve_a_timer(context):
    """Two nodes of one executor echo a message back and forth without end; a timer of a
    third still ticks, and the echo goes on (local delivery hands back to a wait after a
    bounded number of messages; without the bound: 251,901 echoes in 5 s, no tick)."""
    nodes = [Node(name, context=context) for name in ('ping', 'pong', 'clock')]
    pubs = {name: nodes[k].create_publisher(Float64MultiArray, name, QOS)
            for k, name in enumerate(('ping', 'pong'))}
    echoed = []

    def echo(to):
        def on_message(msg):
            echoed.append(to)
            pubs[to].publish(msg)
        return on_message
    nodes[0].create_subscription(Float64MultiArray, 'pong', echo('ping'), QOS)
    nodes[1].create_subscription(Float64MultiArray, 'ping', echo('pong'), QOS)
    ticks = []
    nodes[2].create_timer(0.001, lambda: ticks.append(len(echoed)))
    executor = LineExecutor(context=context)
    for node in nodes:
        executor.add_node(node)
    try:
        end = time.monotonic() + DEADLINE_S
        while not all(p.get_subscription_count() == 1 for p in pubs.values()):
            assert time.monotonic() < end, 'never matched'
            executor.spin_once(timeout_sec=0.01)
        pubs['ping'].publish(Float64MultiArray(data=[1.0]))
        while len(ticks) < 3 or ticks[-1] <= ticks[0]:
            assert time.monotonic() < end, f'{len(echoed)} echoes, ticks {ticks[:5]}'
            executor.spin_once(timeout_sec=1.0)
        assert len(echoed) > 1000, len(echoed)
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
