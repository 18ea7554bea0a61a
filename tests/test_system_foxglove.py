"""The live view: ``run_system.py --live`` serves the line to a Foxglove WebSocket client.

A client speaking the protocol's current subprotocol (``foxglove.sdk.v1``) connects to the
bridge beside a short real-time run, as the Foxglove app does. It starts the line (held by
``--hold`` until then), subscribes to the levels and the conditions, decodes the CDR payloads
of the binary message frames with rclpy, and follows the server time. It publishes a plug on
``/tank_line/cmd/flow_max`` (JSON, as the app sends) and a TPM setpoint (CDR), which must show
in the conditions; a message on a system stream, an invalid plug and payloads that do not
decode must be refused (an error status to the client) and change nothing, neither on the wire
nor in the run's record. Killed, the bridge is respawned by run_system and serves the line
again. Beside a lockstep run it changes nothing: the record equals simulate.py's. Alone, its
server time is /clock, and /clock going back starts a new session.
"""
import json
import signal
import struct
import subprocess
import sys
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64, Float64MultiArray
from websockets.sync.client import connect

from ros2_lite.api.domain import unique_domain_id
from ros2_lite.api.interfaces import message_definition
from system_helpers import assert_records_equal, env, LevelsWatcher, node_process, read_record, \
    run_script, SCRIPTS
from tank_msgs_py import codec, command_codec, contract
from tank_msgs_py.ros_qos import topic_qos
from tank_plant.model import LineParams

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

SUBPROTOCOL = 'foxglove.sdk.v1'
DT_S = 10.0
#: Binary opcodes of the protocol: server MessageData and Time, client MessageData.
MESSAGE_DATA, TIME, CLIENT_MESSAGE_DATA = 0x01, 0x02, 0x01
BOGUS_LEVEL_M = 7.5


class FoxgloveClient:
    """The protocol's client side, just what the test needs (spec: foxglove/ws-protocol)."""

    def __init__(self, ws):
        self.ws = ws
        self.channels = {}      # topic -> advertised channel
        self.statuses = []
        self.times = []         # server time [ns]
        self.frames = {}        # subscription id -> [(log time ns, payload)]
        self.server_info = None

    def receive(self, timeout_s=0.5):
        """Receive one message (or nothing within ``timeout_s``) and file it."""
        try:
            message = self.ws.recv(timeout=timeout_s)
        except TimeoutError:
            return
        if isinstance(message, bytes):
            if message[0] == MESSAGE_DATA:
                sub_id, log_time = struct.unpack_from('<IQ', message, 1)
                self.frames.setdefault(sub_id, []).append((log_time, message[13:]))
            elif message[0] == TIME:
                self.times.append(struct.unpack_from('<Q', message, 1)[0])
            return
        op = json.loads(message)
        if op['op'] == 'serverInfo':
            self.server_info = op
        elif op['op'] == 'advertise':
            self.channels.update((c['topic'], c) for c in op['channels'])
        elif op['op'] == 'status':
            self.statuses.append(op)

    def until(self, predicate, timeout_s, what):
        deadline = time.monotonic() + timeout_s
        while not predicate():
            assert time.monotonic() < deadline, f'timed out waiting for {what}'
            self.receive()

    def send(self, op, **fields):
        self.ws.send(json.dumps(dict(op=op, **fields)))

    def publish(self, channel_id, payload: bytes):
        self.ws.send(struct.pack('<BI', CLIENT_MESSAGE_DATA, channel_id) + payload)


class BridgeBeats:
    """The bridge's heartbeats on /diagnostics, in ``watcher``'s node: each names the port it
    serves on and its process (values of its status: data, not its log; --live 0 picks a
    free port)."""

    def __init__(self, watcher):
        self.watcher = watcher
        #: {pid: port} of every bridge process that beat.
        self.ports = {}

        def on_diagnostics(msg):
            for status in msg.status:
                values = {kv.key: kv.value for kv in status.values}
                if status.name == 'foxglove_bridge' and 'port' in values:
                    self.ports[int(values['pid'])] = int(values['port'])
        watcher.node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS,
                                         on_diagnostics, topic_qos(contract.DIAGNOSTICS))

    def url(self, proc, pid=None, timeout_s=60):
        """The URL of the bridge process ``pid`` (None: of the first that beats)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and proc.poll() is None:
            self.watcher.executor.spin_once(timeout_sec=0.05)
            port = (self.ports.get(pid) if pid is not None
                    else next(iter(self.ports.values()), None))
            if port is not None:
                return f'ws://127.0.0.1:{port}'
        raise AssertionError(f'no heartbeat of the bridge (pid {pid})')


def bridge_status(out):
    """The bridge's entry in processes.json (pid, restarts), None before it is written."""
    try:
        return json.loads((out / 'processes.json').read_text()).get('foxglove_bridge')
    except (OSError, ValueError):
        return None


def stop_leftovers(out):
    """SIGTERM the nodes run_system left running (none, unless it failed to stop them).

    Each by a pidfd on the process processes.json names (its PID and start time): a PID
    reused since by another process is never hit.
    """
    from tank_launch.children import open_child
    left = []
    try:
        status = json.loads((out / 'processes.json').read_text())
    except (OSError, ValueError):
        return left
    for name in status:
        try:
            node = open_child(out / 'processes.json', name, 0.0)
        except ProcessLookupError:
            continue
        with node:
            if node.alive() and node.send_signal(signal.SIGTERM):
                left.append(name)
    return left


def kill_and_follow_the_respawn(out, proc, after_s, beats):
    """SIGKILL the bridge: run_system starts it again, and it serves newer samples."""
    from tank_launch.children import open_child
    with open_child(out / 'processes.json', 'foxglove_bridge', 10.0) as bridge:
        assert bridge.send_signal(signal.SIGKILL), 'the bridge had exited before its kill'
    deadline = time.monotonic() + 30
    while (bridge_status(out) or {}).get('restarts', 0) < 1:
        assert time.monotonic() < deadline and proc.poll() is None, 'bridge not respawned'
        time.sleep(0.05)
    # Respawned: the new process (processes.json) beats with the port it serves on.
    url = beats.url(proc, pid=bridge_status(out)['pid'])
    with connect(url, subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:
        client = FoxgloveClient(ws)
        client.until(lambda: contract.LEVELS in client.channels, 10, 'the levels channel')
        client.send('subscribe', subscriptions=[
            {'id': 1, 'channelId': client.channels[contract.LEVELS]['id']}])
        client.until(lambda: any(t > after_s for t in levels_stamps(client)), 30,
                     'levels after the respawn')


def levels_stamps(client):
    return [deserialize_message(p, Float64MultiArray).data[0]
            for _t, p in client.frames.get(1, [])]


def conditions(client, limits):
    """The conditions the client received (without their stamps)."""
    return [codec.unpack_conditions(deserialize_message(p, Float64MultiArray).data, limits)[1]
            for _t, p in client.frames.get(2, [])]


def talk_to_the_bridge(client, limits, held):
    """Start the held line, watch it, publish refused and valid commands."""
    assert client.ws.subprotocol == SUBPROTOCOL
    client.until(lambda: client.server_info and contract.CONDITIONS in client.channels,
                 10, 'serverInfo and the channels')
    info = client.server_info
    assert {'clientPublish', 'time'} <= set(info['capabilities']), info
    assert {'json', 'cdr'} <= set(info['supportedEncodings']), info
    served = {t.name for t in contract.TOPICS} - {contract.TANK_DEMAND_PATTERN}
    served |= {contract.tank_topic(i) for i in range(1, limits.n_tanks + 1)}
    assert set(client.channels) == served
    levels = client.channels[contract.LEVELS]
    assert (levels['encoding'], levels['schemaName'], levels['schemaEncoding']) == (
        'cdr', contract.FLOAT64_MULTI_ARRAY, 'ros2msg'), levels
    assert levels['schema'] == message_definition(contract.FLOAT64_MULTI_ARRAY)[1]
    assert '\nMSG: std_msgs/MultiArrayDimension\n' in levels['schema']
    # A system stream, the start, an invalid plug (q1 above the line's maximum), then valid
    # commands.
    client.send('advertise', channels=[
        {'id': 1, 'topic': contract.LEVELS, 'encoding': 'json',
         'schemaName': contract.FLOAT64_MULTI_ARRAY},
        {'id': 2, 'topic': contract.CMD_FLOW_MAX, 'encoding': 'json',
         'schemaName': contract.FLOAT64_MULTI_ARRAY},
        {'id': 3, 'topic': contract.CMD_TPM_SETPOINT, 'encoding': 'cdr',
         'schemaName': contract.FLOAT64},
        {'id': 4, 'topic': contract.CMD_START, 'encoding': 'json',
         'schemaName': contract.EMPTY}])
    client.until(lambda: client.statuses, 10, 'the refusal of the levels channel')
    # The line is held (--hold) until someone starts it: here, the Foxglove client.
    client.until(held, 60, 'the line up and held')
    client.publish(4, b'{}')
    client.send('subscribe', subscriptions=[
        {'id': 1, 'channelId': levels['id']},
        {'id': 2, 'channelId': client.channels[contract.CONDITIONS]['id']}])
    client.until(lambda: len(levels_stamps(client)) >= 5, 60, 'five levels samples')
    client.publish(1, json.dumps({'data': [0.0] + [BOGUS_LEVEL_M] * 3}).encode())
    client.publish(2, json.dumps({'data': [1, 2 * limits.q_max_kg_min]}).encode())
    client.until(lambda: len(client.statuses) >= 3, 10, 'three refusals')
    refusals = [s['message'] for s in client.statuses]
    assert all(s['level'] == 2 for s in client.statuses), client.statuses
    assert f'client publish on {contract.LEVELS} refused' in refusals[0], refusals
    # Refused for the supervisor's own reason (the codec's check of the topic).
    with pytest.raises(codec.InvalidMessage) as reason:
        command_codec.parse_cmd_flow_max([1, 2 * limits.q_max_kg_min], limits)
    assert any(f'ignored {contract.CMD_FLOW_MAX}' in r and str(reason.value) in r
               for r in refusals[1:]), (refusals, str(reason.value))
    # Payloads that do not decode are refused too, and the bridge carries on.
    client.publish(2, b'{"data": [2, ')
    client.publish(3, b'\x00\x01\x00\x00garbage')
    client.until(lambda: len(client.statuses) >= 5, 10, 'five refusals')
    assert all('cannot decode' in s['message'] for s in client.statuses[3:]), client.statuses
    # As the Foxglove app publishes a ros2msg type: JSON with every field.
    client.publish(2, json.dumps({'layout': {'dim': [], 'data_offset': 0},
                                  'data': [2, 2500]}).encode())
    client.publish(3, bytes(serialize_message(Float64(data=6000.0))))
    client.until(lambda: any(c.flow_maxima[2] == 2500.0 and c.tpm_setpoint == 6000.0
                             for c in conditions(client, limits)), 30,
                 'the commands in the conditions')


def test_foxglove_client_watches_the_line_and_publishes_commands(tmp_path):
    limits = codec.LineLimits.of(LineParams(n_tanks=3))
    out = tmp_path / 'run'
    scenario = tmp_path / 'quiet.yaml'
    scenario.write_text('name: quiet\nduration_min: 12\nevents: []\n')
    console = open(tmp_path / 'console.txt', 'w')
    domain_id = unique_domain_id()
    # Made before the line starts: if it fails, no line is left running.
    watcher = LevelsWatcher(topics=(contract.COMMAND_LOG,))
    beats = BridgeBeats(watcher)

    def verdicts():
        return sorted((v['topic'], v['accepted'], v['text']) for v in map(
            json.loads, watcher.received[contract.COMMAND_LOG]))
    proc = subprocess.Popen(
        [sys.executable, str(SCRIPTS / 'run_system.py'), '--structure', 'src_tracking',
         '--scenario', str(scenario), '--realtime', '--speed', '60', '--out', str(out),
         '--no-plot', '--hold', '--live', '0', '--domain-id', str(domain_id)],
        env=env(), stdout=console, stderr=subprocess.STDOUT)
    try:
        url = beats.url(proc)
        with connect(url, subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:
            client = FoxgloveClient(ws)
            talk_to_the_bridge(client, limits,
                               held=lambda: 'holding' in (tmp_path / 'console.txt').read_text())
        # The supervisor's verdicts on what reached it: the two valid commands only (the
        # bridge refused the bad plug and the payloads that did not decode itself).
        assert watcher.spin_until(lambda: len(verdicts()) >= 2, 30), verdicts()
        seen = verdicts()
        kill_and_follow_the_respawn(out, proc, max(levels_stamps(client)), beats)
        assert proc.wait(timeout=120) == 0, (tmp_path / 'console.txt').read_text()
    finally:
        watcher.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)   # run_system stops its nodes on SIGINT
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        console.close()
        leftovers = stop_leftovers(out)
    assert not leftovers, f'run_system left {leftovers} running'

    stamps = levels_stamps(client)
    assert np.all(np.diff(stamps) > 0), f'levels stamps not increasing: {stamps}'
    # The log time of a frame is the simulated time of the newest /clock tick, and the
    # server time follows /clock: both within a sample of the data's own stamp.
    for log_time, payload in client.frames[1]:
        t_s = deserialize_message(payload, Float64MultiArray).data[0]
        assert abs(log_time * 1e-9 - t_s) <= DT_S + 1e-9, (log_time, t_s)
    assert np.all(np.diff(client.times) >= 0) and client.times[-1] >= stamps[-1] * 1e9 - 1e-3
    # Nothing refused reached the line: no bogus level on the wire, q1's maximum never moved,
    # and the run's record has the valid plug and setpoint only.
    assert not any(BOGUS_LEVEL_M in deserialize_message(p, Float64MultiArray).data[1:]
                   for _t, p in client.frames[1])
    record = read_record(out / 'timeseries.csv')
    maxima = np.array(record.flow_maxima)
    np.testing.assert_allclose(maxima[:, 1], maxima[0, 1], rtol=0, atol=0,
                               err_msg='q1 maximum changed by a refused command')
    assert maxima[-1, 2] == 2500.0 and record.tpm_setpoint[-1] == 6000.0, (
        maxima[-1], record.tpm_setpoint[-1])
    assert [(topic, accepted) for topic, accepted, _text in seen] == [
        (contract.CMD_FLOW_MAX, True), (contract.CMD_TPM_SETPOINT, True)], seen
    assert seen[0][2].startswith('q2 maximum 2500 kg/min'), seen


def test_lockstep_with_the_bridge_equals_in_process(tmp_path):
    """The bridge only listens: with --live, a lockstep run still equals simulate.py."""
    args = ['--structure', 'src_bias', '--scenario', 'q1_plug', '--duration', 20, '--no-plot']
    result = run_script('run_system.py', *args, '--live', 0, '--out', tmp_path / 'system')
    run_script('simulate.py', *args, '--out', tmp_path / 'sim')
    assert_records_equal(read_record(tmp_path / 'system' / 'timeseries.csv'),
                         read_record(tmp_path / 'sim' / 'timeseries.csv'), atol=1e-9,
                         what='lockstep with --live against simulate.py')
    # The bridge was in the line all along: started once, never respawned, stopped cleanly.
    bridge = json.loads((tmp_path / 'system' / 'processes.json').read_text())['foxglove_bridge']
    assert bridge['restarts'] == 0, bridge
    assert 'exit codes at stop' not in result.stderr, result.stderr


def test_the_server_time_is_the_clock_and_a_new_run_a_new_session(tmp_path):
    """The bridge alone (``ros2 run``): /clock ticks are the server time, and /clock going
    back (the plant started afresh) starts a new session, so clients drop the old run."""
    watcher = LevelsWatcher()
    beats = BridgeBeats(watcher)
    clock = watcher.node.create_publisher(Clock, contract.CLOCK_TOPIC,
                                          topic_qos(contract.CLOCK_TOPIC))
    bridge = node_process('foxglove_bridge', 'tank_foxglove', 'foxglove_bridge', {'port': 0},
                          tmp_path)
    try:
        with bridge:
            url = beats.url(bridge)
            deadline = time.monotonic() + 30
            while clock.get_subscription_count() == 0:
                assert time.monotonic() < deadline, 'the bridge never subscribed to /clock'
                watcher.executor.spin_once(timeout_sec=0.02)
            with connect(url, subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:
                client = FoxgloveClient(ws)
                client.until(lambda: client.server_info, 10, 'serverInfo')
                first_session = client.server_info['sessionId']
                for t_s in (100, 110):
                    clock.publish(Clock(clock=Time(sec=t_s)))
                client.until(lambda: client.times[-2:] == [100 * 10**9, 110 * 10**9], 10,
                             'the server time of both ticks')
                clock.publish(Clock(clock=Time(sec=0)))
                client.until(lambda: client.server_info['sessionId'] != first_session, 10,
                             'a new session')
                client.until(lambda: client.times[-1] == 0, 10, 'the server time back at 0')
    finally:
        watcher.close()
