"""The PLC simulator: an OPC UA server around tank_plant.plc_process.PlcProcess (no ROS).

``ros2 run tank_plant plc_sim`` (or ``scripts/plc_sim.py``) runs the tank line as a PLC
does, on its own clock, and serves it over OPC UA (IEC 62541, asyncua), so the plant node's
OPC UA backend and clients the project did not write (asyncua's ``uals``, ``uaread``, UaExpert)
see the address space a real PLC would give them (docs/plant_io.md)::

    Objects/TankLine                         (namespace urn:tank-line:plc)
        SimTime                 Double [s]   the PLC's clock
        Tank<i>/Level           AnalogItemType [m], EURange 0..H; a lost transmitter:
                                BadSensorFailure and no value
        Tank<i>/TrueLevel       AnalogItemType [m]: the simulator's truth (no real PLC has it)
        Flow<j>/Setpoint        AnalogItemType [kg/min], writable by operators
        Flow<j>/Delivered       AnalogItemType [kg/min]: what the valve passed
        Status/Mode             String 'run' | 'safe' (the watchdog's safe state)
        Status/WatchdogS        Double [wall s]
        Status/Speed            Double [simulated s per wall s]
        Status/TankCount        Int32

NodeIds are strings, ``ns=<urn:tank-line:plc>;s=TankLine.Tank1.Level`` and so on (the tag
map config/plc_tags.yaml names them). Each scan (``--scan-ms``) the server advances the
process to the wall clock and writes every value with the PLC's time as source timestamp.

Security is on by default and cannot be turned off: one endpoint, Basic256Sha256
SignAndEncrypt. The server's certificate is made in ``--pki DIR/own/`` on first start;
a client is trusted when its DER certificate is in ``DIR/trusted/`` (read at each session,
so a copied certificate counts from the next attempt); a refused one is written to
``DIR/rejected/`` and its session fails with BadCertificateUntrusted. Users come from
``--users FILE`` (tank_plant.plc_users: scrypt hashes, roles viewer and operator); an
anonymous session only with ``--allow-anonymous``, as a viewer (tank_plant.plc_access
decides who may do what). A viewer's Write is refused as a whole (BadUserAccessDenied);
an operator's setpoint outside q_min..q_max or not a number is refused per value
(BadOutOfRange, BadTypeMismatch: the kind plc_process's check gives it) and changes nothing.
"""
from __future__ import annotations

import argparse
import asyncio
import datetime
import getpass
import json
import logging
import math
import os
from pathlib import Path
import signal
import socket
import sys
import time
from typing import List, Optional

from tank_msgs_py import checkpoint
from tank_plant import plc_pki, plc_users
from tank_plant.model import LevelNoise, LineParams
from tank_plant.plc_access import certificate_validator, RoleRuleset, UserTable
from tank_plant.plc_process import OUT_OF_RANGE, PlcProcess, RUN, UNKNOWN_FLOW, WRONG_TYPE
from tank_plant.scenario import load_scenario, ScenarioError

NAMESPACE = 'urn:tank-line:plc'
SERVER_URI = 'urn:tank-line:plc-simulator'
ROOT = 'TankLine'
#: UNECE Recommendation 20 codes of the units (OPC UA Part 8 5.6.3: UnitId from the code).
UNITS = {'m': ('MTR', 'metre'), 's': ('SEC', 'second'), 'kg/min': ('F31', 'kilogram per minute')}
UNECE_URI = 'http://www.opcfoundation.org/UA/units/un/cefact'
#: How often the state file is rewritten [wall s] (and at a clean stop).
STATE_EVERY_S = 0.5

#: The OPC UA status code (its name in asyncua's ua.StatusCodes) of each refused write's kind.
REFUSAL_STATUS = {WRONG_TYPE: 'BadTypeMismatch', OUT_OF_RANGE: 'BadOutOfRange',
                  UNKNOWN_FLOW: 'BadOutOfRange'}

log = logging.getLogger('plc_sim')


def node_name(*parts) -> str:
    """The string NodeId of a variable: ``TankLine.Tank1.Level``."""
    return '.'.join((ROOT,) + tuple(str(p) for p in parts))


def unit_id(code: str) -> int:
    """OPC UA's UnitId of a UNECE common code (Part 8 5.6.3)."""
    value = 0
    for char in code:
        value = (value << 8) | ord(char)
    return value


# --- the server ----------------------------------------------------------------------------

class PlcServer:
    """The OPC UA shell of one :class:`PlcProcess` (module docstring)."""

    def __init__(self, process: PlcProcess, pki_dir, users, allow_anonymous: bool,
                 host: str = '127.0.0.1', port: int = 4840, scan_s: float = 0.01,
                 state_file: Optional[str] = None, clock=time.monotonic):
        if not users and not allow_anonymous:
            raise ValueError('no --users file and no --allow-anonymous: nobody could connect')
        self.process = process
        self.pki_dir = Path(pki_dir)
        self.users = users or {}
        self.allow_anonymous = allow_anonymous
        self.host, self.port = host, int(port)
        self.scan_s = float(scan_s)
        self.state_file = state_file
        self.clock = clock
        self.server = None
        self.ns = None
        self._nodes = {}
        self._setpoint_index = {}
        self._last_state_s = -math.inf

    @property
    def endpoint(self) -> str:
        return f'opc.tcp://{self.host}:{self.port}'

    async def start(self) -> None:
        from asyncua import Server, ua

        hosts = sorted({'localhost', '127.0.0.1', socket.gethostname(), self.host})
        cert, key = plc_pki.ensure_own_certificate(self.pki_dir, SERVER_URI,
                                                   'tank_line PLC simulator', hosts)
        server = Server(user_manager=UserTable(self.users, self.allow_anonymous))
        await server.init()
        server.set_endpoint(f'opc.tcp://{self.host}:{self.port}/')
        server.set_server_name('tank_line PLC simulator')
        await server.set_application_uri(SERVER_URI)
        await server.load_certificate(str(cert))
        await server.load_private_key(str(key))
        server.set_security_policy([ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt],
                                   permission_ruleset=RoleRuleset(self.users))
        tokens = [ua.UserNameIdentityToken]
        if self.allow_anonymous:
            tokens.append(ua.AnonymousIdentityToken)
        server.set_identity_tokens(tokens)
        server.set_certificate_validator(certificate_validator(self.pki_dir))
        self.ns = await server.register_namespace(NAMESPACE)
        await self._build(server)
        self._check_writes(server)
        await server.start()
        self.server = server
        self.port = server.bserver.port
        await self._publish()

    async def stop(self) -> None:
        if self.state_file:
            self.save_state()
        if self.server is not None:
            await self.server.stop()
            self.server = None

    def _nodeid(self, name: str):
        from asyncua import ua
        return ua.NodeId(name, self.ns)

    async def _build(self, server) -> None:
        from asyncua import ua
        p = self.process.params
        snap = self.process.snapshot()
        objects = server.nodes.objects
        line = await objects.add_object(self._nodeid(ROOT), ua.QualifiedName(ROOT, self.ns))
        self._nodes['sim_time'] = await self._analog(server, line, node_name('SimTime'),
                                                     'SimTime', snap.sim_time_s, 's', None)
        for i in range(1, p.n_tanks + 1):
            tank = await self._folder(line, node_name(f'Tank{i}'), f'Tank{i}')
            h_max = p.heights_m[i - 1]
            self._nodes[('level', i)] = await self._analog(
                server, tank, node_name(f'Tank{i}', 'Level'), 'Level', 0.0, 'm', (0.0, h_max))
            self._nodes[('true', i)] = await self._analog(
                server, tank, node_name(f'Tank{i}', 'TrueLevel'), 'TrueLevel', 0.0, 'm',
                (0.0, h_max))
        q_range = (p.q_min_kg_min, p.q_max_kg_min)
        for j in range(p.n_flows):
            flow = await self._folder(line, node_name(f'Flow{j}'), f'Flow{j}')
            setpoint = await self._analog(server, flow, node_name(f'Flow{j}', 'Setpoint'),
                                          'Setpoint', snap.setpoints_kg_min[j], 'kg/min',
                                          q_range, writable=True)
            self._nodes[('setpoint', j)] = setpoint
            self._setpoint_index[setpoint.nodeid] = j
            self._nodes[('delivered', j)] = await self._analog(
                server, flow, node_name(f'Flow{j}', 'Delivered'), 'Delivered',
                snap.delivered_kg_min[j], 'kg/min', q_range)
        status = await self._folder(line, node_name('Status'), 'Status')
        for key, name, value, vtype in (
                ('mode', 'Mode', snap.mode, ua.VariantType.String),
                ('watchdog_s', 'WatchdogS', self.process.watchdog_s, ua.VariantType.Double),
                ('speed', 'Speed', self.process.speed, ua.VariantType.Double),
                ('tank_count', 'TankCount', p.n_tanks, ua.VariantType.Int32)):
            self._nodes[key] = await status.add_variable(
                self._nodeid(node_name('Status', name)), ua.QualifiedName(name, self.ns),
                ua.Variant(value, vtype))

    async def _folder(self, parent, nodeid: str, name: str):
        from asyncua import ua
        return await parent.add_object(self._nodeid(nodeid), ua.QualifiedName(name, self.ns))

    async def _analog(self, server, parent, nodeid: str, name: str, value: float, unit: str,
                      eu_range, writable: bool = False):
        """A Double variable of type AnalogItemType with its EngineeringUnits (and EURange)."""
        from asyncua import Node, ua
        item = ua.AddNodesItem()
        item.RequestedNewNodeId = self._nodeid(nodeid)
        item.BrowseName = ua.QualifiedName(name, self.ns)
        item.NodeClass = ua.NodeClass.Variable
        item.ParentNodeId = parent.nodeid
        item.ReferenceTypeId = ua.NodeId(ua.ObjectIds.HasComponent)
        item.TypeDefinition = ua.NodeId(ua.ObjectIds.AnalogItemType)
        attrs = ua.VariableAttributes()
        attrs.DisplayName = ua.LocalizedText(name)
        attrs.Description = ua.LocalizedText(f'{name} [{unit}]')
        attrs.DataType = ua.NodeId(ua.ObjectIds.Double)
        attrs.Value = ua.Variant(float(value), ua.VariantType.Double)
        attrs.ValueRank = ua.ValueRank.Scalar
        access = ua.AccessLevel.CurrentRead.mask
        if writable:
            access |= ua.AccessLevel.CurrentWrite.mask
        attrs.AccessLevel = attrs.UserAccessLevel = access
        attrs.WriteMask = attrs.UserWriteMask = 0
        item.NodeAttributes = attrs
        result = (await server.iserver.isession.add_nodes([item]))[0]
        result.StatusCode.check()
        node = Node(server.iserver.isession, result.AddedNodeId)
        code, text = UNITS[unit]
        units = ua.EUInformation(NamespaceUri=UNECE_URI, UnitId=unit_id(code),
                                 DisplayName=ua.LocalizedText(unit),
                                 Description=ua.LocalizedText(text))
        await node.add_property(self._nodeid(nodeid + '.EngineeringUnits'),
                                ua.QualifiedName('EngineeringUnits', 0),
                                ua.Variant(units, ua.VariantType.ExtensionObject),
                                datatype=ua.ObjectIds.EUInformation)
        if eu_range is not None:
            await node.add_property(self._nodeid(nodeid + '.EURange'),
                                    ua.QualifiedName('EURange', 0),
                                    ua.Variant(ua.Range(*eu_range),
                                               ua.VariantType.ExtensionObject),
                                    datatype=ua.ObjectIds.Range)
        return node

    def _check_writes(self, server) -> None:
        """Setpoint writes go to the process first: each value accepted or refused there."""
        attribute_service = server.iserver.attribute_service
        forward = attribute_service.write

        async def write(params, user=None):
            from asyncua import ua
            results: List[Optional[object]] = [None] * len(params.NodesToWrite)
            setpoints, items = [], []
            rest = []
            for n, item in enumerate(params.NodesToWrite):
                j = self._setpoint_index.get(item.NodeId)
                if j is None or item.AttributeId != ua.AttributeIds.Value:
                    rest.append((n, item))
                    continue
                value = item.Value.Value.Value if item.Value and item.Value.Value else None
                setpoints.append((n, item))
                items.append((j, value))
            if items:
                was = self.process.mode
                checked = self.process.write_items(items, self.clock())
                for (n, item), check in zip(setpoints, checked):
                    if check.accepted:
                        results[n] = ua.StatusCode(ua.StatusCodes.Good)
                        continue
                    log.warning('refused setpoint write to %s: %s', item.NodeId.to_string(),
                                check.reason)
                    results[n] = ua.StatusCode(getattr(ua.StatusCodes,
                                                       REFUSAL_STATUS[check.kind]))
                if any(check.accepted for check in checked):
                    if was != RUN:
                        log.warning('setpoints written at SimTime %.1f s: mode run',
                                    self.process.sim_time_s)
                    await self._publish()
            if rest:
                params.NodesToWrite = [item for _, item in rest]
                for (n, _), status in zip(rest, await forward(params, user)):
                    results[n] = status
            return results

        attribute_service.write = write

    async def _publish(self) -> None:
        """The process's snapshot into the address space (source time: the PLC's clock)."""
        from asyncua import ua
        snap = self.process.snapshot()
        stamp = datetime.datetime(2000, 1, 1, tzinfo=datetime.timezone.utc) + \
            datetime.timedelta(seconds=snap.sim_time_s)
        if self.server is None:
            return
        write = self.server.write_attribute_value

        def value(x, vtype=ua.VariantType.Double, status=ua.StatusCodes.Good):
            if status != ua.StatusCodes.Good:
                return ua.DataValue(ua.Variant(None, ua.VariantType.Null),
                                    StatusCode=ua.StatusCode(status), SourceTimestamp=stamp)
            return ua.DataValue(ua.Variant(x, vtype), SourceTimestamp=stamp)

        nodes = self._nodes
        await write(nodes['sim_time'].nodeid, value(snap.sim_time_s))
        for i, (level, quality, truth) in enumerate(
                zip(snap.levels_m, snap.quality, snap.true_levels_m), start=1):
            status = ua.StatusCodes.Good if quality == 'good' else ua.StatusCodes.BadSensorFailure
            await write(nodes[('level', i)].nodeid, value(level, status=status))
            await write(nodes[('true', i)].nodeid, value(truth))
        for j, (setpoint, delivered) in enumerate(zip(snap.setpoints_kg_min,
                                                      snap.delivered_kg_min)):
            await write(nodes[('setpoint', j)].nodeid, value(setpoint))
            await write(nodes[('delivered', j)].nodeid, value(delivered))
        await write(nodes['mode'].nodeid, value(snap.mode, ua.VariantType.String))

    async def scan(self) -> None:
        """One scan: the process to now, its values out, the state file when due."""
        was = self.process.mode
        self.process.advance_to(self.clock())
        if self.process.mode != was:
            log.warning('watchdog: no setpoint write for %.1f s: safe state (flows %s kg/min) '
                        'at SimTime %.1f s', self.process.watchdog_s,
                        self.process.safe_flows_kg_min, self.process.sim_time_s)
        await self._publish()
        now = self.clock()
        if self.state_file and now - self._last_state_s >= STATE_EVERY_S:
            self._last_state_s = now
            self.save_state()

    def save_state(self) -> None:
        checkpoint.save(self.state_file, self.process.state())

    async def run(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            await self.scan()
            try:
                await asyncio.wait_for(stop.wait(), self.scan_s)
            except asyncio.TimeoutError:
                pass


# --- the command line ----------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='plc_sim', description='The tank line as a PLC: an OPC UA server (no ROS), '
        'Basic256Sha256 SignAndEncrypt (docs/plant_io.md).')
    parser.add_argument('--host', default='127.0.0.1', help='address to listen on')
    parser.add_argument('--port', type=int, default=4840, help='TCP port (0: a free one)')
    parser.add_argument('--ready-file', help='write {"endpoint", "port"} here once listening')
    parser.add_argument('--n-tanks', type=int, default=3)
    parser.add_argument('--speed', type=float, default=1.0,
                        help='simulated seconds per wall second')
    parser.add_argument('--scenario', default='',
                        help='a scenario (name or file) whose physical events the PLC plays: '
                        'flow maxima, leaks, sensor faults')
    parser.add_argument('--watchdog-s', type=float, default=3.0,
                        help='wall seconds without a setpoint write before the safe state')
    parser.add_argument('--safe-flows', default='',
                        help='the safe state\'s flows q0,...,qN [kg/min] (default all 0: '
                        'every valve closed)')
    parser.add_argument('--wait-for-client', action='store_true',
                        help='hold SimTime at its start until the first setpoint write')
    parser.add_argument('--state', help='keep the levels and SimTime in this file across a '
                        'restart (a restored PLC starts in its safe state)')
    parser.add_argument('--scan-ms', type=float, default=10.0, help='scan period [wall ms]')
    parser.add_argument('--noise-m', type=float, default=0.0, help='level noise sigma [m]')
    parser.add_argument('--seed', type=int, default=0, help='seed of the level noise')
    parser.add_argument('--pki', default='plc_pki', help='certificate store: own/, '
                        'trusted/, rejected/')
    parser.add_argument('--users', help='YAML {NAME: {password_hash, role: viewer|operator}}')
    parser.add_argument('--allow-anonymous', action='store_true',
                        help='let anonymous sessions in, as viewers')
    parser.add_argument('--hash-password', action='store_true',
                        help='read a password on stdin, print its hash for --users, exit')
    parser.add_argument('--log-level', default='info')
    return parser


def make_process(args, wall_s: float) -> PlcProcess:
    params = LineParams(n_tanks=args.n_tanks)
    scenario = load_scenario(args.scenario, params) if args.scenario else None
    safe = [float(x) for x in args.safe_flows.split(',')] if args.safe_flows else None
    process = PlcProcess(params, scenario, speed=args.speed, watchdog_s=args.watchdog_s,
                         safe_flows_kg_min=safe, noise=LevelNoise(args.noise_m, args.seed),
                         wait_for_client=args.wait_for_client, start_wall_s=wall_s)
    saved = checkpoint.load(args.state)
    if saved is not None:
        process.restore(saved, wall_s)
        log.warning('restored from %s at SimTime %.1f s: safe state until a setpoint write',
                    args.state, process.sim_time_s)
    return process


def read_password(stream) -> str:
    if stream.isatty():
        return getpass.getpass('password: ')
    return stream.readline().rstrip('\n')


async def serve(args) -> int:
    process = make_process(args, time.monotonic())
    users = plc_users.load_users(args.users) if args.users else {}
    server = PlcServer(process, args.pki, users, args.allow_anonymous, args.host, args.port,
                       args.scan_ms / 1000.0, args.state)
    await server.start()
    log.info('PLC simulator at %s: %d tanks, speed %g, watchdog %g s, %s', server.endpoint,
             process.params.n_tanks, process.speed, process.watchdog_s,
             'users ' + ', '.join(f'{u.name} ({u.role})' for u in users.values())
             if users else 'anonymous viewers only')
    if args.ready_file:
        tmp = Path(args.ready_file + '.tmp')
        tmp.write_text(json.dumps({'endpoint': server.endpoint, 'port': server.port,
                                   'certificate': str(plc_pki.own_dir(args.pki)
                                                      / plc_pki.CERT_NAME)}))
        os.replace(tmp, args.ready_file)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        await server.run(stop)
    finally:
        await server.stop()
    return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.hash_password:
        try:
            print(plc_users.hash_password(read_password(sys.stdin)))
        except ValueError as exc:
            print(f'plc_sim: {exc}', file=sys.stderr)
            return 2
        return 0
    logging.basicConfig(level=args.log_level.upper(),
                        format='[%(levelname)s] [%(asctime)s] [%(name)s]: %(message)s')
    # asyncua logs every refused session at ERROR with a traceback: ours says why, once.
    logging.getLogger('asyncua').setLevel(logging.CRITICAL)
    try:
        return asyncio.run(serve(args))
    except (plc_users.UsersError, ScenarioError, ValueError, OSError) as exc:
        print(f'plc_sim: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0


if __name__ == '__main__':
    sys.exit(main())
