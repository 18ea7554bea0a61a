"""Bad input on every subscribed topic is reported as an error and ignored.

The cases are injected in two short lockstep runs, one for the streams the nodes send each
other (received by the plant, the stations, the supervisor and the start script's recorder)
and one for the commands people send (received by the supervisor), so that a receiver that
breaks on one kind does not hide how the other is handled. In a run each case has its own
publisher, with the topic's own QoS. The line is brought up held (``run_system.py --hold``)
and this test starts it only once every case's receiver and every node's /rosout are matched:
a lockstep run takes a second or two, less than discovery of a late joiner can. Once the
run is stepping (the test follows /clock), each
bad message is published again and again, stamped with the current sample where the message
carries a stamp (so that, if a node took it, it would act on it at once), until the
receiving node has reported the refusal on /rosout; then the run goes on to its end. Per
case (one test id):

* the codec refuses the message for the case's reason (its key phrase);
* the receiving node reported that reason on /rosout while the run was going: level ERROR,
  the node's name, and the codec's reason for that very message (contract text);
* its run completed, and the record equals the in-process simulation of the same run bit
  for bit: no bad input changed any state.

A case that a node took instead of refusing fails: no ERROR with its reason, and a record
that differs from the clean one wherever the message would have changed a sample.
"""
import math
import subprocess
import sys
import time

import pytest
import rclpy
from rcl_interfaces.msg import Log
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Empty, Float64, Float64MultiArray, String

from ros2_lite.api.domain import unique_domain_id
from system_helpers import assert_records_equal, env, read_record, run_script, SCRIPTS
from tank_alarms.alarm_node import COMMAND_LOG_KEYS
from tank_alarms.commands import CommandRefused, parse_alarm_command
from tank_msgs_py import codec, command_codec, contract
from tank_msgs_py.ros_qos import topic_qos
from tank_plant.model import LineParams

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group('test_system_bad_input')]

NAN, INF = math.nan, math.inf
DT_S = 10.0
#: Simulated minutes: the q3 plug at 10 min happens in the run, and every refusal normally
#: arrives within the first few samples after the run starts stepping.
DURATION_MIN = 30
ARGS = ['--structure', 'src_tracking', '--scenario', 'q3_plug', '--duration', DURATION_MIN,
        '--no-plot']
#: The nodes of the run (each logs to /rosout).
NODES = ('plant', 'supervisor', 'alarms', 'src_tank_1', 'src_tank_2', 'src_tank_3')
WALL_LIMIT_S = 180.0
LIMITS = codec.LineLimits.of(LineParams())

#: How a receiving node checks a message of each topic (the codec function it applies).
CHECKS = {
    contract.FLOW_SETPOINTS: codec.unpack_setpoints,
    contract.CONDITIONS: codec.unpack_conditions,
    contract.DISTURBANCES: codec.unpack_disturbances,
    contract.LEVELS: codec.unpack_levels,
    contract.APPLIED_FLOWS: codec.unpack_flows,
    contract.tank_topic(2): lambda data, limits: codec.unpack_demand(data, limits, 2),
    contract.CMD_STRUCTURE: lambda data, limits: codec.parse_structure(data),
    contract.CMD_FLOW_MAX: command_codec.parse_cmd_flow_max,
    contract.CMD_LEAK: command_codec.parse_cmd_leak,
    contract.CMD_SENSOR: command_codec.parse_cmd_sensor,
    contract.CMD_TPM_SETPOINT: command_codec.parse_cmd_tpm_setpoint,
    contract.CMD_LEVEL_SETPOINT: command_codec.parse_cmd_level_setpoint,
    contract.CMD_ALARM: lambda data, limits: alarm_command(data),
    contract.COMMAND_LOG: lambda data, limits: command_codec.unpack_json(
        data, contract.COMMAND_LOG, COMMAND_LOG_KEYS),
}


def alarm_command(text):
    """The alarm node's check: its parse's reason is what it reports."""
    try:
        return parse_alarm_command(text)
    except CommandRefused as exc:
        raise codec.InvalidMessage(str(exc)) from None


#: Topics whose first element is the sample stamp [s].
STAMPED = {contract.FLOW_SETPOINTS, contract.CONDITIONS, contract.DISTURBANCES,
           contract.LEVELS, contract.APPLIED_FLOWS, contract.tank_topic(2)}

# (case id, topic, type, data, node that must refuse it, key phrase of the reason)
CASES = [
    ('setpoint_nan', contract.FLOW_SETPOINTS, Float64MultiArray, [0.0, 0, NAN, 4500.0],
     'plant', 'not a finite number'),
    ('setpoint_negative', contract.FLOW_SETPOINTS, Float64MultiArray, [0.0, 3, -5.0],
     'plant', 'negative flow'),
    ('setpoint_above_max', contract.FLOW_SETPOINTS, Float64MultiArray, [0.0, 3, 1e5],
     'plant', 'above the maximum'),
    ('setpoint_bad_index', contract.FLOW_SETPOINTS, Float64MultiArray, [0.0, 7, 100.0],
     'plant', 'first flow index 7 outside 0..3'),
    ('setpoint_too_many', contract.FLOW_SETPOINTS, Float64MultiArray, [0.0, 2, 1.0, 1.0, 1.0],
     'plant', 'exceed q0..q3'),
    ('conditions_length', contract.CONDITIONS, Float64MultiArray, [0.0, 1.0, 4500.0],
     'plant', 'expected 10 values, got 3'),
    ('conditions_structure', contract.CONDITIONS, Float64MultiArray,
     [0.0, 9.0, 4500.0, 9000.0, 9000.0, 9000.0, 9000.0, 4.0, 4.0, 4.0], 'src_tank_2',
     'structure code 9 outside'),
    ('disturbances_length', contract.DISTURBANCES, Float64MultiArray, [0.0, 4500.0, 3500.0],
     'plant', 'expected 14 values, got 3'),
    ('disturbances_negative_leak', contract.DISTURBANCES, Float64MultiArray,
     [0.0, 4500.0, 9000.0, 9000.0, 9000.0, 0.0, -3.0, 0.0] + [0.0] * 6, 'plant',
     'negative flow'),
    ('disturbances_sensor_mode', contract.DISTURBANCES, Float64MultiArray,
     [0.0, 4500.0, 9000.0, 9000.0, 9000.0, 0.0, 0.0, 0.0, 0.0, 7.0, 0.0, 0.0, 0.0, 0.0],
     'plant', 'sensor mode code 7 outside'),
    # A bad reading (INF, outside 0..H) is one tank's reading lost, which the station
    # handles (tests/test_core_sensors.py); a bad quality code is a bad message.
    ('levels_quality', contract.LEVELS, Float64MultiArray, [0.0, 4.0, 4.0, 4.0, 0, 5, 0],
     'src_tank_2', 'reading quality 5 outside'),
    ('levels_quality_nan', contract.LEVELS, Float64MultiArray,
     [0.0, 4.0, 4.0, 4.0, 0, NAN, 0], 'src_tank_1', 'reading quality nan'),
    ('levels_length', contract.LEVELS, Float64MultiArray, [0.0, 4.0, 4.0], 'supervisor',
     'expected 7 values'),
    ('applied_negative', contract.APPLIED_FLOWS, Float64MultiArray,
     [0.0, 4500.0, -1.0, 4500.0, 4500.0], 'src_tank_1', 'negative flow'),
    ('demand_above_max', contract.tank_topic(2), Float64MultiArray,
     [0.0, 4500.0, 20000.0, 4500.0, 0.0, 0.0, 0.0], 'src_tank_1', 'above the maximum'),
    ('cmd_structure_unknown', contract.CMD_STRUCTURE, String, 'bogus', 'supervisor',
     "unknown structure 'bogus'"),
    ('cmd_flow_max_index', contract.CMD_FLOW_MAX, Float64MultiArray, [7.0, 100.0],
     'supervisor', 'flow index 7 outside 0..3'),
    ('cmd_flow_max_negative', contract.CMD_FLOW_MAX, Float64MultiArray, [3.0, -5.0],
     'supervisor', 'negative flow'),
    ('cmd_flow_max_nan', contract.CMD_FLOW_MAX, Float64MultiArray, [3.0, NAN],
     'supervisor', 'not a finite number'),
    ('cmd_flow_max_length', contract.CMD_FLOW_MAX, Float64MultiArray, [3.0],
     'supervisor', 'got 1 values'),
    ('cmd_flow_max_measured_flag', contract.CMD_FLOW_MAX, Float64MultiArray, [3.0, 3500.0, 0.5],
     'supervisor', 'measured must be 1 or 0'),
    ('cmd_leak_negative', contract.CMD_LEAK, Float64MultiArray, [2.0, -10.0], 'supervisor',
     'negative leak'),
    ('cmd_leak_tank', contract.CMD_LEAK, Float64MultiArray, [9.0, 10.0], 'supervisor',
     'tank 9 outside 1..3'),
    ('cmd_sensor_mode', contract.CMD_SENSOR, String, '2 melted', 'supervisor',
     "unknown mode 'melted'"),
    ('cmd_sensor_stuck_range', contract.CMD_SENSOR, String, '2 stuck 9', 'supervisor',
     'stuck reading 9.0 m of tank 2 outside'),
    ('cmd_tpm_inf', contract.CMD_TPM_SETPOINT, Float64, INF, 'supervisor',
     'not a finite number'),
    ('cmd_tpm_above_max', contract.CMD_TPM_SETPOINT, Float64, 20000.0, 'supervisor',
     'above the maximum'),
    ('cmd_level_tank', contract.CMD_LEVEL_SETPOINT, Float64MultiArray, [0.0, 4.0],
     'supervisor', 'tank 0 outside 1..3'),
    ('cmd_level_high', contract.CMD_LEVEL_SETPOINT, Float64MultiArray, [2.0, 50.0],
     'supervisor', 'outside 0..8.0 m'),
    ('cmd_alarm_no_sender', contract.CMD_ALARM, String, 'ack all', 'alarms',
     'who sends it: by NAME'),
    ('cmd_alarm_verb', contract.CMD_ALARM, String, 'silence tpm_moved by ana', 'alarms',
     "unknown verb 'silence'"),
    ('cmd_alarm_shelve_forever', contract.CMD_ALARM, String, 'shelve tpm_moved inf by ana',
     'alarms', 'shelve for 0 < MINUTES <= 480'),
    ('command_log_not_json', contract.COMMAND_LOG, String, '{accepted: yes', 'alarms',
     'not JSON'),
    ('command_log_keys', contract.COMMAND_LOG, String, '{"topic": "/x"}', 'alarms',
     'expected a JSON object with topic, accepted, text'),
]
IDS = [c[0] for c in CASES]


def group_of(case):
    """The run ``case`` is injected in: 'streams' (between nodes, stamped) or 'commands'."""
    return 'streams' if CASES[IDS.index(case)][1] in STAMPED else 'commands'


#: /rosout as rcl offers it (rcl_qos_profile_rosout_default): a late subscriber still gets
#: what was logged before it matched.
ROSOUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


def codec_reason(topic, data):
    """The reason the codec gives for ``data`` on ``topic`` (what the node must report)."""
    with pytest.raises(codec.InvalidMessage) as refused:
        CHECKS[topic](data, LIMITS)
    return str(refused.value)


def make_message(msg_type, data, t_s=None):
    msg = msg_type()
    if msg_type is Float64MultiArray:
        values = [float(x) for x in data]
        if t_s is not None:
            values[0] = t_s
        msg.data = values
    else:
        msg.data = data
    return msg


class Injector:
    """Publishes each of ``cases`` until its node refused it during the run; follows /rosout."""

    def __init__(self, context, cases):
        self.cases = cases
        self.node = rclpy.create_node('bad_input_injector', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.publishers = {case: self.node.create_publisher(msg_type, topic, topic_qos(topic))
                           for case, topic, msg_type, *_ in cases}
        self.reasons = {case: codec_reason(topic, data) for case, topic, _t, data, *_ in cases}
        self.sent = {case[0]: 0 for case in cases}
        self.refusals = {}      # case -> the /rosout Log that reported it
        self.refused_at_s = {}  # case -> the newest /clock sample when the report came
        self.errors = []        # every ERROR on /rosout, for the failure messages
        self.t_s = None         # newest sample on /clock
        self.node.create_subscription(Clock, contract.CLOCK_TOPIC, self.on_clock,
                                      topic_qos(contract.CLOCK_TOPIC))
        self.rosout = self.node.create_subscription(Log, '/rosout', self.on_log, ROSOUT_QOS)
        self.start_publisher = self.node.create_publisher(
            Empty, contract.CMD_START, topic_qos(contract.CMD_START))

    def unmatched(self, nodes):
        """What this injector has not matched yet: cases without a receiver, /rosout."""
        missing = [case for case, publisher in self.publishers.items()
                   if publisher.get_subscription_count() == 0]
        if self.rosout.get_publisher_count() < len(nodes):
            missing.append(f'/rosout of {len(nodes)} nodes '
                           f'({self.rosout.get_publisher_count()} matched)')
        if self.start_publisher.get_subscription_count() == 0:
            missing.append(contract.CMD_START)
        return missing

    def matched(self, nodes):
        return not self.unmatched(nodes)

    def start_line(self):
        self.start_publisher.publish(Empty())

    def on_clock(self, msg):
        self.t_s = msg.clock.sec + msg.clock.nanosec * 1e-9

    def on_log(self, log):
        if log.level < Log.ERROR:
            return
        self.errors.append(log)
        for case, _topic, _type, _data, node_name, _words in self.cases:
            if (case not in self.refusals and log.level == Log.ERROR
                    and log.name == node_name and self.reasons[case] in log.msg):
                self.refusals[case] = log
                self.refused_at_s[case] = self.t_s

    def publish_pending(self):
        """Once the run has stepped, publish each case not yet refused (stamped now)."""
        if not self.t_s:
            return
        for case, topic, msg_type, data, _node, _words in self.cases:
            publisher = self.publishers[case]
            if case in self.refusals or publisher.get_subscription_count() == 0:
                continue
            publisher.publish(make_message(msg_type, data,
                                           self.t_s if topic in STAMPED else None))
            self.sent[case] += 1

    def close(self):
        self.matched_at_end = {case: publisher.get_subscription_count()
                               for case, publisher in self.publishers.items()}
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture(scope='module')
def clean_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('clean')
    run_script('simulate.py', *ARGS, '--out', out)
    return read_record(out / 'timeseries.csv')


@pytest.fixture(scope='module')
def injected_runs(tmp_path_factory):
    """``run(group)``: the run with the group's cases injected, made on first use."""
    runs = {}

    def run(group):
        if group not in runs:
            cases = [c for c in CASES if group_of(c[0]) == group]
            runs[group] = injected_run(tmp_path_factory.mktemp(group), cases)
        return runs[group]
    return run


def injected_run(tmp, cases, also=None):
    """One run with ``cases`` injected: its exit status, output, record and /rosout.

    ``also``: another sender (``matched()``, ``publish()``) that the held line waits for
    and that publishes in the same loop (tests/test_system_isolation.py's intruder).
    """
    context = Context()
    rclpy.init(context=context, domain_id=unique_domain_id())
    out, console = tmp / 'run', tmp / 'run_system.out'
    injector = Injector(context, cases)
    proc = None
    try:
        with open(console, 'w') as sink:
            proc = subprocess.Popen(
                [sys.executable, str(SCRIPTS / 'run_system.py'), *map(str, ARGS), '--hold',
                 '--out', str(out), '--domain-id', str(unique_domain_id())],
                env=env(), stdout=sink, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + WALL_LIMIT_S
        # The line holds before its first sample until this process has matched every
        # receiver of its cases and hears every node's /rosout; then it starts the line.
        while not (injector.matched(NODES) and (also is None or also.matched())) \
                and proc.poll() is None:
            injector.executor.spin_once(timeout_sec=0.05)
            assert time.monotonic() < deadline, (
                f'injector not matched within {WALL_LIMIT_S:g} s: {injector.unmatched(NODES)}')
        injector.start_line()
        while proc.poll() is None and time.monotonic() < deadline:
            if also is not None:
                also.publish()
            injector.publish_pending()
            injector.executor.spin_once(timeout_sec=0.01)
        proc.wait(timeout=60)
        # Refusals still on their way to us.
        deadline = time.monotonic() + 2.0
        while len(injector.refusals) < len(cases) and time.monotonic() < deadline:
            injector.executor.spin_once(timeout_sec=0.05)
    finally:
        if proc is not None and proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=30)
        injector.close()
        rclpy.try_shutdown(context=context)
    record = read_record(out / 'timeseries.csv') if proc.returncode == 0 else None
    return dict(returncode=proc.returncode, output=console.read_text(), record=record,
                injector=injector)


@pytest.mark.parametrize('case', IDS)
def test_codec_refuses_the_case_for_its_reason(case):
    _case, topic, _type, data, _node, words = CASES[IDS.index(case)]
    assert words in codec_reason(topic, data), f'{case}: {codec_reason(topic, data)}'


@pytest.mark.parametrize('case', IDS)
def test_bad_input_is_reported_and_ignored(case, injected_runs, clean_run):
    _case, topic, _type, _data, node_name, _words = CASES[IDS.index(case)]
    run = injected_runs(group_of(case))
    injector = run['injector']
    assert run['returncode'] == 0, (
        f'run failed with the {group_of(case)} cases injected:\n{run["output"]}')
    assert injector.sent[case] > 0, (
        f'no subscriber of {topic} was ever matched (newest /clock seen: {injector.t_s}, '
        f'matched subscriptions at the end: {injector.matched_at_end[case]})')
    reason = injector.reasons[case]
    refusal = injector.refusals.get(case)
    seen = '\n'.join(f'  {log.name}: {log.msg}' for log in injector.errors[-20:])
    assert refusal is not None, (
        f'{node_name} reported no ERROR "{reason}" on /rosout during the run for {case} '
        f'(sent {injector.sent[case]}); last errors:\n{seen}')
    # Published only once /clock had passed sample 0; reported before the run's last sample.
    t_s = injector.refused_at_s[case]
    assert 0.0 < t_s < DURATION_MIN * 60.0, f'{case} reported at t = {t_s} s, not during the run'
    # The run holds several cases: name those not reported, the likely cause of a difference.
    unreported = sorted(set(injector.sent) - set(injector.refusals)) or 'none'
    assert_records_equal(run['record'], clean_run, atol=0.0,
                         what=f'run with {case} and the other {group_of(case)} cases injected '
                              f'(cases not reported: {unreported})')
