"""The executor of the line's nodes: rclpy's single-threaded executor with a kept wait set.

rclpy's executor (7.1, ``Executor._wait_for_ready_callbacks``) builds a new wait set for every
wait: it gathers every entity of every node it spins, enters each entity's handle, makes the
wait set, and after the wait walks every entity again to find the ready ones. Its cost grows
with the entities of the process, for every wait, and a lockstep sample is a chain of waits
(one hop per tank). An empty ``spin_once`` of nodes of 5 subscriptions (with rclpy's default
event handlers) and a timer each took 0.25 ms for one node, 0.63 ms for 6 and 9.9 ms for 53,
as many as the nodes of a 50-tank line in one container (docs/deployment.md, "Composition").

:class:`LineExecutor` gathers the entities, enters their handles and makes the wait set once,
and again only when the entities change. It looks for a change only after rclpy said there
may be one: a node calls its executor's ``wake()`` whenever it makes or destroys an entity or
a waitable (rclpy 7.1 node.py), and ``add_node`` and ``remove_node`` change the nodes. Each
wait refills the kept wait set and finds the ready entities by their pointers. Callbacks run
one at a time in the spinning thread, in rclpy's order (node by node: timers, subscriptions,
guard conditions, clients, services; waitables first). A timer's or a subscription's plain
callback (not ``async``), nearly all of the line's, runs as rclpy's handler runs it, without
rclpy's coroutine, Task and wake-ups of the executor (:class:`_Ran`); every other one, and
an ``async`` callback, through rclpy's own handler (``Executor._make_handler``).

Local delivery: a message that one of its nodes publishes to a topic that one of its nodes
subscribes is taken at once, before the next wait, by the subscription's plain callback
(:meth:`LineExecutor._deliver_locally`). Fast DDS hands a message to a reader of the same
process within ``publish``, so a lockstep chain through the nodes of one container costs
one wait, not one per hop. Such publishers get a ``publish`` that notes the topic
(:class:`_Noted`), rclpy's own again when the wait set goes. What is not there yet, or
whose callback is ``async``, is left to the next wait, as any message.

A batch that rclpy's loop handles in ways this one does not copy takes rclpy's own loop: a
wait on some nodes only, a timeout given as rclpy's ``TimeoutObject``
(spin_until_future_complete), or a task still pending (a coroutine callback waiting for
something). A timeout in seconds (``spin_once(timeout_sec=...)``, as the coordinator spins)
is this loop's: it waits on the kept wait set until work is ready or the time is up (rclpy's
``TimeoutException`` then; 0: look once, do not wait).
"""
from __future__ import annotations

from collections import deque
from contextlib import ExitStack
import inspect
import time
from typing import Dict, List, Optional, Tuple

from rclpy.exceptions import InvalidHandle
from rclpy.executors import (ConditionReachedException, ExternalShutdownException,
                             ShutdownException, SingleThreadedExecutor, TimeoutException)
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription
from rclpy.utilities import timeout_sec_to_nsec

#: The order in which rclpy yields the ready entities of one node: (rank, the node's list of
#: them (rclpy 7.1 node.py; its public properties of the same names without ``_`` iterate
#: them), the wait set's name for their kind).
_KINDS = ((0, '_timers', 'timer'), (1, '_subscriptions', 'subscription'),
          (2, '_guards', 'guard_condition'), (3, '_clients', 'client'),
          (4, '_services', 'service'))
_WAITABLES = '_Node__waitables'
_PUBLISHERS = '_publishers'
#: Local deliveries between two waits, at most (a 50-tank composed lockstep sample made 260:
#: 93,589 in 360 samples, with 940 waits).
LOCAL_DELIVERIES_PER_WAIT = 2000


def _signature(nodes) -> Tuple[int, ...]:
    """What changes when a node gains or loses an entity: per node and list, its length and
    the identity of its last entity (a new one is appended; a kept wait set holds the old
    ones, so no identity is reused while it is kept)."""
    out: List[int] = []
    for node in nodes:
        out.append(id(node))
        for entities in [getattr(node, attr) for _rank, attr, _kind in _KINDS] + \
                [getattr(node, _WAITABLES), getattr(node, _PUBLISHERS)]:
            out.append(len(entities))
            out.append(id(entities[-1]) if entities else 0)
    return tuple(out)


class _Noted:
    """A publisher's ``publish`` that also notes its topic for local delivery: the executor
    then takes the message from its own subscriptions to the topic before it waits again."""

    __slots__ = ('publish', 'topic', 'notes')

    def __init__(self, publish, topic: str, notes):
        self.publish, self.topic, self.notes = publish, topic, notes

    def __call__(self, msg) -> None:
        self.publish(msg)
        self.notes.append(self.topic)


class _WaitSet:
    """The entities of some nodes, their handles entered, and the wait set that holds them."""

    def __init__(self, executor: 'LineExecutor', nodes, signature):
        self.signature = signature
        self.stack = ExitStack()
        self.guards = []             # the nodes' guard conditions, (guard, node)
        self.waitables = []          # (waitable, node, sort key)
        #: Per wait-set kind: [(handle, entity, node, sort key)]; the key orders the ready
        #: work as rclpy does: waitables first, then node by node, by kind and creation.
        self.entries = {kind: [] for _rank, _attr, kind in _KINDS}
        self.by_pointer = {kind: {} for _rank, _attr, kind in _KINDS}
        #: Local delivery: per topic that a publisher of these nodes publishes on, its
        #: subscriptions among them [(subscription, node, sort key)], in rclpy's order.
        self.local: Dict[str, list] = {}
        #: The publishers whose ``publish`` is a :class:`_Noted` (rclpy's own at close).
        self.noted: list = []
        try:
            self._enter(executor, nodes)
            self._note_local(executor, nodes)
        except BaseException:
            self.close()
            raise

    def _enter(self, executor, nodes):
        counts = {kind: 0 for _rank, _attr, kind in _KINDS}
        events = 0
        for index, node in enumerate(nodes):
            for order, waitable in enumerate(node.waitables):
                if self._entered(waitable):
                    self.waitables.append((waitable, node, (0, index, order)))
                    number = waitable.get_num_entities()
                    counts['subscription'] += number.num_subscriptions
                    counts['guard_condition'] += number.num_guard_conditions
                    counts['timer'] += number.num_timers
                    counts['client'] += number.num_clients
                    counts['service'] += number.num_services
                    events += number.num_events
            for rank, attr, kind in _KINDS:
                for order, entity in enumerate(getattr(node, attr)):
                    if self._entered(entity.handle):
                        self._add(kind, entity.handle, entity, node, (1, index, rank, order))
                        if kind == 'guard_condition':
                            self.guards.append((entity, node))
        for guard in (executor._guard, executor._sigint_gc):
            if self._entered(guard.handle):
                self._add('guard_condition', guard.handle, guard, None, None)
        context = executor._context
        self.stack.enter_context(context.handle)
        for kind, entries in self.entries.items():
            counts[kind] += len(entries)
        self.wait_set = _rclpy.WaitSet(counts['subscription'], counts['guard_condition'],
                                       counts['timer'], counts['client'], counts['service'],
                                       events, context.handle)
        ws = self.wait_set
        self.adders = tuple((add, [entry[0] for entry in self.entries[kind]]) for add, kind in (
            (ws.add_subscription, 'subscription'), (ws.add_guard_condition, 'guard_condition'),
            (ws.add_timer, 'timer'), (ws.add_client, 'client'), (ws.add_service, 'service')))

    def _note_local(self, executor, nodes):
        subscribed: Dict[str, list] = {}
        for _handle, sub, node, key in self.entries['subscription']:
            subscribed.setdefault(sub.topic_name, []).append((sub, node, key))
        for node in nodes:
            for publisher in getattr(node, _PUBLISHERS):
                try:
                    topic = publisher.topic_name
                except InvalidHandle:     # destroyed meanwhile (its node drops it)
                    continue
                if topic in subscribed and not isinstance(publisher.publish, _Noted):
                    self.local[topic] = subscribed[topic]
                    publisher.publish = _Noted(publisher.publish, topic, executor._published)
                    self.noted.append(publisher)

    def _entered(self, handle) -> bool:
        try:
            self.stack.enter_context(handle)
        except Exception as exc:          # rclpy's InvalidHandle: destroyed meanwhile
            if type(exc).__name__ != 'InvalidHandle':
                raise
            return False
        return True

    def _add(self, kind, handle, entity, node, key):
        self.entries[kind].append((handle, entity, node, key))
        self.by_pointer[kind][handle.pointer] = (entity, node, key)

    def wait(self, timeout_nsec: int):
        """Wait; return the ready entities as {kind: [(entity, node, key)]}."""
        ws = self.wait_set
        ws.clear_entities()
        for add, handles in self.adders:
            for handle in handles:
                add(handle)
        for waitable, _node, _key in self.waitables:
            waitable.add_to_wait_set(ws)
        ws.wait(timeout_nsec)
        ready = {}
        for _rank, _attr, kind in _KINDS:
            pointers = ws.get_ready_entities(kind)
            if pointers:
                table = self.by_pointer[kind]
                ready[kind] = [table[p] for p in pointers if p in table]
        return ready

    def close(self):
        for publisher in self.noted:
            if isinstance(vars(publisher).get('publish'), _Noted):
                del publisher.publish        # rclpy's own again
        self.noted = []
        self.stack.close()


def _call_subscription(sub) -> None:
    """Take one message and call the callback with it (rclpy 7.1's _take_subscription and
    await_or_execute, for a plain callback)."""
    try:
        with sub.handle:
            msg_info = sub.handle.take_message(sub.msg_type, sub.raw)
    except InvalidHandle:         # destroyed meanwhile: no work, as rclpy
        return
    if msg_info is None:
        return
    if sub._callback_type is Subscription.CallbackType.MessageOnly:
        sub.callback(msg_info[0])
    else:
        sub.callback(*msg_info)


def _call_timer(tmr) -> None:
    """Mark the timer called and call its callback (rclpy 7.1's _take_timer)."""
    try:
        with tmr.handle:
            tmr.handle.call_timer()
    except InvalidHandle:
        return
    tmr.callback()


class _Ran:
    """A timer's or a subscription's plain callback, run when called as rclpy's handler runs
    it: unless the executor is shut down, inside the entity's callback group (entered, else
    nothing runs, and left) and the executor's work tracker, the message taken first.
    Without rclpy's coroutine, Task and two wake-ups of the executor's guard condition per
    callback. It answers what ``spin_once`` asks of rclpy's Task: an error is kept for
    ``exception()`` and ``result()`` (``Exception`` only, as a Task catches)."""

    __slots__ = ('_executor', '_entity', '_call', '_exception')

    def __init__(self, executor, entity, call):
        self._executor, self._entity, self._call = executor, entity, call
        self._exception = None

    def __call__(self) -> None:
        executor, entity = self._executor, self._entity
        group = entity.callback_group
        if executor._is_shutdown or not group.beginning_execution(entity):
            return
        try:
            with executor._work_tracker:
                self._call(entity)
        except Exception as exc:
            self._exception = exc
        finally:
            group.ending_execution(entity)

    def exception(self):
        return self._exception

    def result(self):
        if self._exception is not None:
            raise self._exception


class LineExecutor(SingleThreadedExecutor):
    """A single-threaded executor that keeps its wait set while its entities stay the same."""

    def __init__(self, *, context=None):
        super().__init__(context=context)
        self._kept: Optional[_WaitSet] = None
        self._in_wait = False
        #: Set before rclpy's wake-up (module docstring), cleared before the entities are
        #: looked at: a change made while they are looked at is looked for again.
        self._may_have_changed = True
        #: Per timer and subscription: (its callback, whether that is plain, not async).
        self._plain: Dict[object, Tuple[object, bool]] = {}
        #: The topics published on by the nodes' publishers that have local subscriptions,
        #: once per message, in order (_Noted; appended from any thread).
        self._published = deque()
        self._local_budget = LOCAL_DELIVERIES_PER_WAIT

    def wake(self) -> None:
        self._may_have_changed = True
        super().wake()

    def add_node(self, node) -> bool:
        self._may_have_changed = True
        return super().add_node(node)

    def remove_node(self, node) -> None:
        self._may_have_changed = True
        super().remove_node(node)

    def shutdown(self, timeout_sec: Optional[float] = None) -> bool:
        done = super().shutdown(timeout_sec)
        if not self._in_wait:          # else the spinning thread lets it go (in the loop)
            self._release()
        return done

    def _release(self):
        kept, self._kept = self._kept, None
        self._plain = {}
        if kept is not None:
            kept.close()
        self._published.clear()      # what was published is still waited on, as any message

    def _handler(self, entity, node, take, call):
        """What runs the entity's work: a :class:`_Ran` of ``call`` for a timer's or a
        subscription's plain callback, else rclpy's own handler of ``take`` (its Task awaits
        an async callback)."""
        if call is not None and self._is_plain(entity):
            return _Ran(self, entity, call)
        return self._make_handler(entity, node, take)

    def _is_plain(self, entity) -> bool:
        """Whether the entity's callback is plain (not ``async``), as last seen."""
        callback = entity.callback
        known = self._plain.get(entity)
        if known is None or known[0] is not callback:
            known = self._plain[entity] = (callback, not inspect.iscoroutinefunction(callback))
        return known[1]

    def _wait_for_ready_callbacks(self, timeout_sec=None, nodes=None,
                                  condition=lambda: False):
        in_seconds = timeout_sec is None or isinstance(timeout_sec, (int, float))
        if nodes is not None or not in_seconds:
            self._release()
            yield from super()._wait_for_ready_callbacks(timeout_sec, nodes, condition)
            return
        timeout_nsec = timeout_sec_to_nsec(timeout_sec)      # -1: no timeout
        end_ns = None if timeout_nsec < 0 else time.monotonic_ns() + timeout_nsec
        try:
            while not self._is_shutdown and not condition():
                with self._tasks_lock:
                    self._tasks = [t for t in self._tasks
                                   if not (t[0].done() or t[0].cancelled())]
                    pending = bool(self._tasks)
                if pending:
                    self._release()
                    yield from super()._wait_for_ready_callbacks(timeout_sec, nodes,
                                                                 condition)
                    return
                left_ns = -1 if end_ns is None else max(0, end_ns - time.monotonic_ns())
                if (yield from self._one_wait(left_ns)):
                    return
                if end_ns is not None and time.monotonic_ns() >= end_ns:
                    break             # the time is up: the kept wait set stays kept
            else:
                self._release()
                if self._is_shutdown:
                    raise ShutdownException()
                raise ConditionReachedException()
        except GeneratorExit:
            # The batch was dropped, not failed: rclpy's wait_for_ready_callbacks makes a new
            # generator when its arguments change (the coordinator's spin_once(0.02), then
            # timeout 0). The kept wait set still holds every entity.
            raise
        except BaseException:
            self._release()
            raise
        raise TimeoutException()

    def _one_wait(self, timeout_nsec: int = -1):
        """Wait once on every node's entities (at most ``timeout_nsec``; -1: until something
        is ready), yield the ready work; True if there was any."""
        if self._kept is None or self._may_have_changed:
            self._may_have_changed = False
            nodes = self.get_nodes()
            signature = _signature(nodes)
            if self._kept is None or self._kept.signature != signature:
                self._release()
                self._kept = _WaitSet(self, nodes, signature)
        kept = self._kept
        for guard, _node in kept.guards:
            if guard._executor_triggered:     # triggered but not handled: again (as rclpy)
                guard.trigger()
        self._in_wait = True
        try:
            ready = kept.wait(timeout_nsec)
        finally:
            self._in_wait = False
        if self._is_shutdown:
            raise ShutdownException()
        if not self._context.ok():
            raise ExternalShutdownException()
        self._local_budget = LOCAL_DELIVERIES_PER_WAIT
        guards = ready.get('guard_condition', ())
        for guard, _node, _key in guards:
            guard._executor_triggered = True
        work = []
        for waitable, node, key in kept.waitables:
            if waitable.is_ready(kept.wait_set) and waitable.callback_group.can_execute(
                    waitable):
                work.append((key, waitable, node, self._take_waitable, None))
        for kind, take, call in (('timer', self._take_timer, _call_timer),
                                 ('subscription', self._take_subscription, _call_subscription),
                                 ('client', self._take_client, None),
                                 ('service', self._take_service, None)):
            for entity, node, key in ready.get(kind, ()):
                if kind == 'timer' and not entity.handle.is_timer_ready():
                    continue      # rclpy's workaround for a cancelled timer
                work.append((key, entity, node, take, call))
        for guard, node, key in guards:
            if key is not None:   # the executor's own guards have no callback
                work.append((key, guard, node, self._take_guard_condition, None))
        # A callback yielded earlier may change what a later one can do; rclpy checks the
        # callback group at the yield, and so does this loop.
        work.sort(key=lambda w: w[0])
        yielded = False
        for _key, entity, node, take, call in work:
            if entity.callback_group.can_execute(entity):
                yielded = True
                yield self._handler(entity, node, take, call), entity, node
            yielded = (yield from self._deliver_locally(kept)) or yielded
        return (yield from self._deliver_locally(kept)) or yielded

    def _deliver_locally(self, kept):
        """Yield the callbacks of the local subscriptions to what was published since: each
        takes its message now, where a wait would find it ready (Fast DDS hands a message to
        a reader of the same process within ``publish``). What is not there yet, or not plain,
        is left to the next wait. At most LOCAL_DELIVERIES_PER_WAIT between two waits: nodes
        that answer each other for ever (a ping-pong) do not starve the rest, whose work
        the next wait finds. True if it yielded any."""
        published, yielded = self._published, False
        while published and self._local_budget > 0:
            for sub, node, _key in kept.local.get(published.popleft(), ()):
                if self._is_plain(sub) and sub.callback_group.can_execute(sub):
                    yielded = True
                    self._local_budget -= 1
                    yield _Ran(self, sub, _call_subscription), sub, node
        return yielded
