"""The OPC UA session of the plant node to a PLC (asyncua, in a thread of its own).

:class:`PlcLink` is the I/O of tank_plant.plc_io's rules: the node never waits on the
network. A thread runs asyncio with one session at a time:

1. connect, Basic256Sha256 SignAndEncrypt, with the node's own certificate
   (``pki_dir/own/``, made on first start, tank_plant.plc_pki) and the user's credentials;
   look up the tag map's namespace and check the PLC's tank count against the line's;
2. read every ``poll_s`` all the line's values in one Read (one scan of the PLC): the newest
   read waits in :meth:`PlcLink.take_read`;
3. write the setpoints :meth:`PlcLink.write` queued at once (the newest win), and again
   every third of the PLC's watchdog as its keepalive; a value the PLC refuses
   (BadUserAccessDenied, BadOutOfRange, ...) is reported with its node id;
4. on any failure (refused, closed, timed out) it reports why, drops the session and tries
   again after a backoff (tank_plant.plc_io.Backoff).

What happened goes to :meth:`PlcLink.take_events` as (kind, text): ``connected``,
``failed``, ``refused`` (a write).
"""
from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from typing import List, Optional, Sequence, Tuple

from tank_plant.plc_io import Backoff, PlcRead
from tank_plant.plc_pki import ensure_own_certificate
from tank_plant.tag_map import TagMap

#: The plant node's application URI (its certificate's SubjectAltName).
CLIENT_URI = 'urn:tank-line:plant-node'
CLIENT_NAME = 'tank_line plant_node'
CONNECTED, FAILED, REFUSED = 'connected', 'failed', 'refused'


class PlcLink:
    """One PLC, read and written from a background thread (module docstring)."""

    def __init__(self, endpoint: str, tag_map: TagMap, n_tanks: int, pki_dir: str,
                 user: Optional[str], password: Optional[str], poll_s: float,
                 timeout_s: float = 2.0, backoff: Optional[Backoff] = None):
        self.endpoint = endpoint
        self.tag_map = tag_map
        self.n_tanks = n_tanks
        self.cert_path, self.key_path = ensure_own_certificate(
            pki_dir, CLIENT_URI, CLIENT_NAME)
        self.user, self.password = user, password
        self.poll_s = float(poll_s)
        self.timeout_s = float(timeout_s)
        self.backoff = backoff or Backoff()
        #: What the PLC says of itself once connected: speed, watchdog_s, tank_count.
        self.info: dict = {}
        self._lock = threading.Lock()
        self._read: Optional[Tuple[float, PlcRead]] = None
        self._events: List[Tuple[str, str]] = []
        self._pending: Optional[Tuple[float, ...]] = None
        self._written: Optional[Tuple[float, ...]] = None
        #: Setpoint writes the PLC took in this link's life (each read carries the count).
        self.writes = 0
        #: Why the PLC refused the last setpoint write ('' : it took it, or none yet).
        self.refused = ''
        self._loop: Optional[asyncio.AbstractEventLoop] = None
        self._wake: Optional[asyncio.Event] = None
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name='plc link')

    # --- the node's side (any thread) -------------------------------------------------

    def start(self) -> None:
        # asyncua logs each refused or dropped session with a traceback on stderr; the link
        # reports every failure once, with its status code, as an event (the node's log).
        logging.getLogger('asyncua').setLevel(logging.CRITICAL)
        self._thread.start()

    def stop(self, timeout_s: float = 3.0) -> None:
        self._stopping.set()
        self._poke()
        self._thread.join(timeout_s)

    def take_read(self) -> Optional[Tuple[float, PlcRead]]:
        """The newest read since the last call: (wall time [s], read), or None."""
        with self._lock:
            read, self._read = self._read, None
        return read

    def take_events(self) -> List[Tuple[str, str]]:
        with self._lock:
            events, self._events = self._events, []
        return events

    def write(self, setpoints_kg_min: Sequence[float]) -> None:
        """Write q_0..q_N [kg/min] as soon as the session can (a newer call replaces it)."""
        with self._lock:
            self._pending = tuple(float(q) for q in setpoints_kg_min)
        self._poke()

    def _poke(self) -> None:
        loop, wake = self._loop, self._wake
        if loop is not None and wake is not None:
            try:
                loop.call_soon_threadsafe(wake.set)
            except RuntimeError:        # its loop has closed: the link is stopping
                pass

    def _event(self, kind: str, text: str) -> None:
        with self._lock:
            self._events.append((kind, text))

    # --- the link's thread ------------------------------------------------------------

    def _run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._wake = asyncio.Event()
        while not self._stopping.is_set():
            try:
                await self._session()
            except Exception as exc:        # every failure of a session: report, back off
                if self._stopping.is_set():
                    break
                self._event(FAILED, _describe(exc))
            delay = self.backoff.next_delay_s()
            try:
                await asyncio.wait_for(self._wait_stop(), delay)
            except asyncio.TimeoutError:
                pass

    async def _wait_stop(self) -> None:
        while not self._stopping.is_set():
            self._wake.clear()
            await self._wake.wait()

    async def _session(self) -> None:
        from asyncua import Client, ua
        from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

        client = Client(self.endpoint, timeout=self.timeout_s)
        client.application_uri = CLIENT_URI
        client.name = client.description = CLIENT_NAME
        if self.user:
            client.set_user(self.user)
            client.set_password(self.password or '')
        await client.set_security(SecurityPolicyBasic256Sha256, str(self.cert_path),
                                  str(self.key_path),
                                  mode=ua.MessageSecurityMode.SignAndEncrypt)
        await asyncio.wait_for(client.connect(), self.timeout_s * 2)
        try:
            await self._serve(client)
        finally:
            try:
                await asyncio.wait_for(client.disconnect(), 1.0)
            except Exception:           # a dead link cannot be closed politely
                pass

    async def _serve(self, client) -> None:
        namespace = self.tag_map.namespace
        index = await client.get_namespace_index(namespace) if namespace else None
        tags = self.tag_map.for_line(self.n_tanks, index)
        node = client.get_node
        info = {}
        for key, nodeid in tags.status.items():
            if key != 'mode':
                info[key] = (await client.read_values([node(nodeid)]))[0]
        if 'tank_count' in info and int(info['tank_count']) != self.n_tanks:
            raise RuntimeError(f'the PLC at {self.endpoint} has {info["tank_count"]} tanks, '
                               f'the line {self.n_tanks}: not this line\'s PLC')
        self.info = info
        n = self.n_tanks
        reads = ([tags.sim_time] + list(tags.levels) + list(tags.delivered)
                 + list(tags.true_levels or ()) + ([tags.status['mode']]
                                                   if 'mode' in tags.status else []))
        read_nodes = [node(x) for x in reads]
        setpoint_nodes = [node(x) for x in tags.setpoints]
        watchdog_s = info.get('watchdog_s')
        keepalive_s = (float(watchdog_s) / 3.0 if isinstance(watchdog_s, (int, float))
                       and watchdog_s > 0 else 1.0)
        self.backoff.reset()
        self._event(CONNECTED, f'connected to {self.endpoint} ({n} tanks; '
                    + ', '.join(f'{k} {v}' for k, v in sorted(info.items())) + ')')
        last_write_s = -math.inf
        while not self._stopping.is_set():
            writes = self.writes        # the writes done before this read is sent
            values = await client.read_attributes(read_nodes)
            now = time.monotonic()
            sim_time = values[0].Value.Value if values[0].Value is not None else math.nan
            if not values[0].StatusCode.is_good():
                raise RuntimeError(f'the PLC\'s clock {tags.sim_time} reads '
                                   f'{values[0].StatusCode.name}')
            levels = [(_value(dv), _status(dv)) for dv in values[1:1 + n]]
            delivered = [_value(dv) for dv in values[1 + n:2 + 2 * n]]
            rest = values[2 + 2 * n:]
            truth = [_value(dv) for dv in rest[:n]] if tags.true_levels else None
            mode = rest[-1].Value.Value if 'mode' in tags.status and rest else None
            read = PlcRead.of(sim_time, levels, delivered, truth, mode, writes)
            with self._lock:
                self._read = (now, read)
                pending, self._pending = self._pending, None
            if pending is None and self._written is not None and \
                    now - last_write_s > keepalive_s:
                pending = self._written
            if pending is not None:
                await self._write(client, setpoint_nodes, pending)
                last_write_s = time.monotonic()
            self._wake.clear()
            try:
                await asyncio.wait_for(self._wake.wait(), self.poll_s)
            except asyncio.TimeoutError:
                pass

    async def _write(self, client, nodes, setpoints: Tuple[float, ...]) -> None:
        from asyncua import ua

        values = [ua.DataValue(ua.Variant(float(q), ua.VariantType.Double)) for q in setpoints]
        try:
            results = await client.uaclient.write_attributes(
                [x.nodeid for x in nodes], values, ua.AttributeIds.Value)
        except ua.UaStatusCodeError as exc:
            # The whole request refused (e.g. BadUserAccessDenied: a viewer's session).
            self._refused(', '.join(x.nodeid.to_string() for x in nodes), _describe(exc))
            return
        self._written = setpoints
        self.writes += 1
        bad = [(x.nodeid.to_string(), r.name) for x, r in zip(nodes, results) if not r.is_good()]
        if bad:
            self._refused(', '.join(n for n, _ in bad), ', '.join(sorted({r for _, r in bad})))
        else:
            self.refused = ''

    def _refused(self, node_ids: str, why: str) -> None:
        self.refused = f'the PLC refused the setpoint write to {node_ids}: {why}'
        self._event(REFUSED, self.refused)


def _value(dv) -> float:
    value = dv.Value.Value if dv.Value is not None else None
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) \
        else math.nan


def _status(dv) -> int:
    return 0 if dv.StatusCode is None else int(dv.StatusCode.value)


def _describe(exc: BaseException) -> str:
    """A failure as the log says it: its OPC UA status name where it has one."""
    name = type(exc).__name__
    text = str(exc)
    if isinstance(exc, (asyncio.TimeoutError, TimeoutError)):
        return 'timed out'
    if isinstance(exc, (ConnectionError, OSError)):
        return f'{name}: {exc.strerror or text}' if isinstance(exc, OSError) else text
    return f'{name}: {text}' if text else name
