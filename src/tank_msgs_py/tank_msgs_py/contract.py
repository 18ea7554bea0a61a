"""The topic contract of the tank line: every topic's name, type, QoS, units and layout.

This table is the one place where topic names and message layouts are spelled;
``docs/topics.md`` is generated from it (``scripts/make_topics_doc.py``) and a test checks
that the two agree. Pure Python: no rclpy here (the ``ros_*`` modules beside it hold the
rclpy side: QoS profiles, messages, parameters, the node entry point).

Conventions
-----------
* Types come from common_interfaces / rosgraph_msgs only, so ``ros2 topic pub`` and
  ``ros2 topic echo`` work on any ROS 2 install without this project's interfaces.
* Units are the report's: levels in m, flows in kg/min. ROS time (``/clock``) is in seconds.
* Machine-to-machine topics are ``std_msgs/msg/Float64MultiArray`` whose ``data[0]`` is the
  **sample stamp**: the simulated time ``t = k dt`` in seconds of the sample the message
  belongs to. ``layout.dim[0].label`` lists the fields, so ``ros2 topic echo`` is readable.
  The stamp lets every node assemble a sample from several topics without relying on the
  arrival order across topics (which DDS does not guarantee), which makes lockstep
  deterministic.
* Command topics (``/tank_line/cmd/...``) are for people and scripts: no stamp; the
  supervisor validates them and applies them at the next sample.
* Knowledge (the ``knows`` column): what a topic tells. The controllers (stations, MPC) read
  only what a real station can see: the **measured** levels (sensor readings, with noise),
  the **valve feedback** (flows the valves delivered) and the **operator**'s conditions
  (limits and setpoints the operator knows: measured plugs only). **Truth** topics (the true
  levels, the true flow maxima and the leaks: unmeasured disturbances) are for the plant and
  the recorder: no controller subscribes to them (CONTROLLER_TOPICS, checked on the graph
  by tests/test_system_unmeasured.py).
* QoS: everything reliable. The active structure, the MPC status and the start command
  are transient-local with depth 1, so a late joiner gets the value in force. Sample streams
  keep the last 1000 samples (so that a recorder that lags never loses one); the stamped
  streams the controllers and the plant need (levels, applied flows, conditions, demands,
  flow setpoints) are transient-local too, so that a node that (re)starts gets the current
  sample: a restarted plant gets the setpoints of the sample it stopped at.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
import re
from typing import List, Optional, Tuple

FLOAT64_MULTI_ARRAY = 'std_msgs/msg/Float64MultiArray'
FLOAT64 = 'std_msgs/msg/Float64'
STRING = 'std_msgs/msg/String'
EMPTY = 'std_msgs/msg/Empty'
CLOCK = 'rosgraph_msgs/msg/Clock'
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'

#: QoS profile names (see tank_msgs_py.ros_qos.qos_profile).
LATCHED = 'latched'      # reliable, transient local, keep last 1
STREAM = 'stream'        # reliable, volatile, keep last 1000
LATCHED_STREAM = 'latched_stream'  # reliable, transient local, keep last 1000
CLOCK_QOS = 'clock'      # reliable (best effort would drop ticks), volatile, keep last 1000


class Structure(StrEnum):
    """The control structures, the one definition every node, script and test uses.

    A member is its name as a string (``Structure.MPC == 'mpc'``), so parameters, YAML and
    ``ros2 topic pub`` take the plain names. The order is the order of the codes in the
    conditions message (``structure_code``): append new structures, never reorder.
    """

    PI_OUTLET = 'pi_outlet'
    SRC = 'src'
    SRC_BIAS = 'src_bias'
    SRC_TRACKING = 'src_tracking'
    MPC = 'mpc'

    @property
    def code(self) -> int:
        """The structure's code on the wire (index in declaration order)."""
        return list(Structure).index(self)

    @property
    def is_src(self) -> bool:
        """Whether the per-tank stations drive the valves (every structure but the MPC)."""
        return self is not Structure.MPC

    @classmethod
    def from_code(cls, code: int) -> 'Structure':
        return list(cls)[code]

    @classmethod
    def parse(cls, name: str, src_only: bool = False) -> 'Structure':
        """The structure called ``name``; ValueError naming the choices if there is none."""
        allowed = SRC_STRUCTURES if src_only else STRUCTURES
        if name not in allowed:
            raise ValueError(f"unknown structure '{name}', expected one of {', '.join(allowed)}")
        return cls(name)


#: Plant events on the events topic: a tank full (the excess leaves as overflow) or empty.
OVERFLOW, DRY = 'overflow', 'dry'
PLANT_EVENT_KINDS = (OVERFLOW, DRY)

#: Level transmitter faults (tank_plant.sensors), in code order on the disturbances topic
#: and by name on the sensor command: append new modes, never reorder.
SENSOR_OK, SENSOR_LOST, SENSOR_FROZEN, SENSOR_STUCK, SENSOR_SPIKE = (
    'ok', 'lost', 'frozen', 'stuck', 'spike')
SENSOR_MODES = (SENSOR_OK, SENSOR_LOST, SENSOR_FROZEN, SENSOR_STUCK, SENSOR_SPIKE)
#: The modes whose value matters: the stuck reading, the spike's offset [m].
SENSOR_VALUED_MODES = (SENSOR_STUCK, SENSOR_SPIKE)
#: A reading's quality on the levels topic, after OPC UA's status severities and
#: DiagnosticStatus: good, uncertain (usable with care), bad (no reading: the level is NaN,
#: REP 117).
READING_GOOD, READING_UNCERTAIN, READING_BAD = 0, 1, 2
READING_QUALITIES = ('good', 'uncertain', 'bad')

#: Every structure's name, in code order, and those run by the stations.
STRUCTURES: Tuple[str, ...] = tuple(s.value for s in Structure)
SRC_STRUCTURES: Tuple[str, ...] = tuple(s.value for s in Structure if s.is_src)
#: The SRC structure that takes over from a lost or failed MPC (windup-free, see
#: docs/structures.md).
DEFAULT_FALLBACK = Structure.SRC_TRACKING


#: What a topic tells (module docstring, "Knowledge").
MEASURED = 'measured'
VALVE_FEEDBACK = 'valve feedback'
OPERATOR = 'operator'
TRUTH = 'truth (plant only)'
CONTROL = 'control'
TOOLS = '-'


@dataclass(frozen=True)
class Topic:
    name: str
    type: str
    qos: str
    publishers: str
    subscribers: str
    layout: str
    units: str
    description: str
    knows: str = TOOLS


#: The line's node names (a standby's adds tank_msgs_py.redundancy's suffix).
PLANT_NODE, SUPERVISOR_NODE, MPC_NODE, ALARMS_NODE = 'plant', 'supervisor', 'mpc', 'alarms'


def station_name(tank: int) -> str:
    """Node name of tank ``tank``'s station (1-based)."""
    return f'src_tank_{tank}'


_STATION_NAME = re.compile(r'src_tank_([1-9][0-9]*)')


def station_tank(name: str) -> Optional[int]:
    """The tank whose station :func:`station_name` names ``name``, None for another name."""
    match = _STATION_NAME.fullmatch(name)
    return None if match is None else int(match.group(1))


def owned_flows(tank: Optional[int], n_tanks: int) -> range:
    """The flows a controller sets, as indices of q_0..q_N: station ``tank`` its outlet q_i,
    station 1 also the TPM q_0 (its inlet); the MPC (``tank`` None) every flow. Its
    flow_setpoints messages carry these, from the first (``first_flow_index``) on."""
    if tank is None:
        return range(0, n_tanks + 1)
    if not 1 <= tank <= n_tanks:
        raise ValueError(f'tank {tank} outside 1..{n_tanks}')
    return range(0 if tank == 1 else tank, tank + 1)


def setpoint_owner(first: int, count: int, n_tanks: int) -> Optional[str]:
    """The controller whose flow_setpoints have this layout (:func:`owned_flows`; None:
    nobody's). With one tank the MPC's and station 1's are alike: the MPC's."""
    flows = range(first, first + count)
    if flows == owned_flows(None, n_tanks):
        return MPC_NODE
    for tank in {1, first}:
        if 1 <= tank <= n_tanks and flows == owned_flows(tank, n_tanks):
            return station_name(tank)
    return None


def tank_topic(tank: int) -> str:
    """Demand topic of tank ``tank``'s station (1-based)."""
    return f'/tank_line/tank_{tank}/demand'


def is_tank_topic(name: str) -> bool:
    """Whether ``name`` is a station's demand topic (TANK_DEMAND_PATTERN)."""
    return re.fullmatch(r'/tank_line/tank_[1-9]\d*/demand', name) is not None


CLOCK_TOPIC = '/clock'
LEVELS = '/tank_line/levels'
APPLIED_FLOWS = '/tank_line/applied_flows'
APPLIED_MAXIMA = '/tank_line/applied_flow_maxima'
EVENTS = '/tank_line/events'
CONDITIONS = '/tank_line/conditions'
DISTURBANCES = '/tank_line/plant/disturbances'
TRUE_LEVELS = '/tank_line/plant/true_levels'
STRUCTURE = '/tank_line/structure'
FLOW_SETPOINTS = '/tank_line/flow_setpoints'
SETPOINT_RECEIPTS = '/tank_line/plant/setpoint_receipts'
MPC_DIAGNOSTICS = '/tank_line/mpc/diagnostics'
MPC_STATUS = '/tank_line/mpc/status'
MPC_ESTIMATE = '/tank_line/mpc/estimate'
CMD_STRUCTURE = '/tank_line/cmd/structure'
CMD_FLOW_MAX = '/tank_line/cmd/flow_max'
CMD_LEAK = '/tank_line/cmd/leak'
CMD_SENSOR = '/tank_line/cmd/sensor'
CMD_TPM_SETPOINT = '/tank_line/cmd/tpm_setpoint'
CMD_LEVEL_SETPOINT = '/tank_line/cmd/level_setpoint'
CMD_START = '/tank_line/cmd/start'
CMD_DRIVE = '/tank_line/cmd/drive'
COMMAND_LOG = '/tank_line/command_log'
FALLBACK = '/tank_line/fallback'
CMD_ALARM = '/tank_line/cmd/alarm'
ALARMS_ACTIVE = '/tank_line/alarms/active'
ALARM_EVENTS = '/tank_line/alarms/events'
DIAGNOSTICS = '/diagnostics'
HEALTH = '/tank_line/health'
PACE = '/tank_line/pace'

#: Health levels (diagnostic_msgs/DiagnosticStatus: OK, WARN, ERROR, STALE).
OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = ('OK', 'WARN', 'ERROR', 'STALE')
#: Every node's heartbeat on /diagnostics, on the wall clock, at a period that follows the
#: line's pace (the plant's PACE topic, tank_msgs_py.pace): a node not heard for
#: HEARTBEAT_MISSES of the periods its own beats announce (HEARTBEAT_PERIOD_KEY) is STALE.
#: Fastest at x60 (a 167 ms sample): 0.05 s, so a dead or stopped node is seen within 0.2 s,
#: inside the 500 ms a redundant DCS pair is specified for and within 2 samples (Honeywell's
#: C300 beats every 20 ms for 50-100 ms regulatory failover). Slower lines beat slower, up to
#: 1 s at x1 (a 10 s sample: seen within 4 s, under half a sample); in lockstep, or before
#: the plant's pace is heard, every 0.5 s. Beating at 20 Hz whatever the pace, the 53
#: processes of a 50-tank line spent the 2 cores here on their heartbeats and came up in
#: none of 156 s; at 0.5 s they were up in 50 s. A node alive but stuck in a callback stops
#: beating after ros_diagnostics.EXECUTOR_STALL_S.
HEARTBEAT_FASTEST_S = 0.05
HEARTBEAT_SLOWEST_S = 1.0
HEARTBEAT_UNPACED_S = 0.5
#: In real time a node beats this many times per sample's wall time (within the two bounds).
HEARTBEAT_BEATS_PER_SAMPLE = 10.0 / 3.0
HEARTBEAT_MISSES = 4
#: The value of every beat that says the period the node beats at [s].
HEARTBEAT_PERIOD_KEY = 'heartbeat_period_s'
#: The plant's pace, latched: [dt_s, speed]; speed 0 means lockstep (as fast as the answers).
PACE_FIELDS = ['dt_s', 'speed']
LOCKSTEP_SPEED = 0.0

#: Values of every heartbeat: JSON {topic: count} of the endpoints the node has matched, per
#: topic it subscribes to (publishers) and per topic it publishes (subscriptions).
MATCHED_PUBLISHERS = 'matched_publishers'
MATCHED_SUBSCRIPTIONS = 'matched_subscriptions'
TANK_DEMAND_PATTERN = '/tank_line/tank_<i>/demand'


def levels_fields(n: int) -> List[str]:
    """The levels topic: the stamp, each tank's reading and its quality (READING_*)."""
    return (['t_s'] + [f'h{i}_m' for i in range(1, n + 1)]
            + [f'h{i}_quality' for i in range(1, n + 1)])


def flows_fields(n: int) -> List[str]:
    return ['t_s'] + [f'q{j}_kg_min' for j in range(n + 1)]


def maxima_fields(n: int) -> List[str]:
    return ['t_s'] + [f'q{j}_max_kg_min' for j in range(n + 1)]


def true_levels_fields(n: int) -> List[str]:
    return ['t_s'] + [f'h{i}_true_m' for i in range(1, n + 1)]


def disturbances_fields(n: int) -> List[str]:
    return (['t_s'] + [f'q{j}_max_kg_min' for j in range(n + 1)]
            + [f'leak{i}_kg_min' for i in range(1, n + 1)]
            + [f'sensor{i}_mode' for i in range(1, n + 1)]
            + [f'sensor{i}_value_m' for i in range(1, n + 1)])


def conditions_fields(n: int) -> List[str]:
    return (['t_s', 'structure_code', 'tpm_setpoint_kg_min']
            + [f'q{j}_max_kg_min' for j in range(n + 1)]
            + [f'h{i}_sp_m' for i in range(1, n + 1)])


DEMAND_FIELDS = ['t_s', 'outlet_demand_kg_min', 'inlet_demand_kg_min', 'outlet_offer_kg_min',
                 'v_kg_min', 'p_term_kg_min', 'i_term_kg_min']
#: The setpoints and demand messages name their publisher (its node name) in a second
#: ``layout.dim`` whose label is this prefix and the name: the plant counts setpoints of one
#: flow and sample from two publishers, and a standby sees its partner's answers.
PUBLISHER_LABEL_PREFIX = 'publisher='
#: A setpoint receipt names the publisher of the setpoints it acknowledges in a layout label
#: with this prefix (the receipt's own publisher is the plant).
RECEIVED_FROM_LABEL_PREFIX = 'from='
RECEIPT_FIELDS = ['t_s', 'first_flow_index', 'n_flows']
MPC_DIAGNOSTIC_FIELDS = ['t_s', 'solve_time_s', 'success', 'iterations', 'cost',
                         'fallback_used', 'consecutive_failures']


def mpc_estimate_fields(n: int) -> List[str]:
    """The offset-free MPC's estimator state (tank_mpc.estimator), per tank and flow."""
    tanks = range(1, n + 1)
    return (['t_s'] + [f'h{i}_hat_m' for i in tanks] + [f'd{i}_hat_kg_min' for i in tanks]
            + [f'h{i}_var_m2' for i in tanks] + [f'd{i}_var_kg2_min2' for i in tanks]
            + [f'e{i}_m' for i in tanks] + [f'q{j}_bound_kg_min' for j in range(n + 1)])


TOPICS: Tuple[Topic, ...] = (
    Topic(CLOCK_TOPIC, CLOCK, CLOCK_QOS, 'plant', 'all nodes (use_sim_time)',
          'clock = t_k', 's', 'Simulated time, one tick per sample.'),
    Topic(LEVELS, FLOAT64_MULTI_ARRAY, LATCHED_STREAM, 'plant',
          'stations, mpc, supervisor, recorder', '[t_s, h1..hN, h1_quality..hN_quality]',
          'm, -', 'Levels the sensors read at the sample time t_k (the true levels plus the '
          'measurement noise, if any), each with its quality: 0 good, 1 uncertain, 2 bad '
          '(no reading: NaN, REP 117). A bad reading drops that tank\'s reading only. '
          '[t_s, h1..hN] is accepted too (quality good, NaN bad).', MEASURED),
    Topic(TRUE_LEVELS, FLOAT64_MULTI_ARRAY, LATCHED_STREAM, 'plant', 'recorder',
          '[t_s, h1_true..hN_true]', 'm', 'True levels at t_k (equal to the levels without '
          'noise). Not for controllers.', TRUTH),
    Topic(APPLIED_FLOWS, FLOAT64_MULTI_ARRAY, LATCHED_STREAM, 'plant',
          'stations, mpc, recorder', '[t_s, q0..qN]', 'kg/min',
          'Flows delivered over [t_k - dt, t_k) (mean); at t_0 the initial flows.',
          VALVE_FEEDBACK),
    Topic(APPLIED_MAXIMA, FLOAT64_MULTI_ARRAY, LATCHED_STREAM, 'plant', 'recorder',
          '[t_s, q0_max..qN_max]', 'kg/min',
          'Flow maxima the plant applied over [t_k - dt, t_k) (what the valves could pass, '
          'unmeasured plugs included); at t_0 the initial ones. Not for controllers.', TRUTH),
    Topic(EVENTS, STRING, STREAM, 'plant', 'recorder, people',
          'JSON {"t_min", "tank", "kind"}', 'min',
          'Physical limits reached: "overflow" or "dry" (edge-triggered).', TRUTH),
    Topic(CONDITIONS, FLOAT64_MULTI_ARRAY, LATCHED_STREAM, 'supervisor',
          'plant, stations, mpc, recorder',
          '[t_s, structure_code, tpm_setpoint, q0_max..qN_max, h1_sp..hN_sp]', 'kg/min, m',
          'Operating conditions in force at t_k, as the operator knows them: measured plugs '
          'only (structure_code indexes STRUCTURES).', OPERATOR),
    Topic(DISTURBANCES, FLOAT64_MULTI_ARRAY, LATCHED_STREAM, 'supervisor', 'plant, recorder',
          '[t_s, q0_max..qN_max, leak1..leakN, sensor1_mode..sensorN_mode, '
          'sensor1_value..sensorN_value]', 'kg/min, -, m',
          'What the plant does over [t_k, t_k + dt): the true flow maxima (measured and '
          'unmeasured plugs), the leak out of each tank and each level transmitter\'s fault '
          '(mode code indexes SENSOR_MODES; value: the stuck reading or the spike [m]). '
          'Not for controllers.', TRUTH),
    Topic(STRUCTURE, STRING, LATCHED, 'supervisor', 'people, tools',
          'structure name', '-', 'The active control structure (for people; nodes use '
          'the code in the conditions, which is stamped).'),
    Topic(TANK_DEMAND_PATTERN, FLOAT64_MULTI_ARRAY, LATCHED_STREAM, 'station i',
          'stations i-1 and i+1, recorder',
          '[t_s, outlet_demand, inlet_demand, outlet_offer, v, p_term, i_term]', 'kg/min',
          'Station i\'s demands: MV1 on q_i, MV2 on q_{i-1} (q_max = no claim), the outlet '
          'flow offered to the downstream bias update, and PI telemetry. Published by the '
          'member of the pair that drives; layout.dim[1].label = "publisher=<node>".', CONTROL),
    Topic(FLOW_SETPOINTS, FLOAT64_MULTI_ARRAY, LATCHED_STREAM, 'active stations or mpc',
          'plant, supervisor',
          '[t_s, first_flow_index, q_first, ...]', 'kg/min',
          'Flow setpoints after the min selectors for flows first..first+n-1 (station 1: '
          'q0, q1; station i: q_i; mpc: q0..qN). layout.dim[1].label = "publisher=<node>" '
          'names the publisher (a standby that drives: src_tank_<i>_standby, mpc_standby).',
          CONTROL),
    Topic(SETPOINT_RECEIPTS, FLOAT64_MULTI_ARRAY, STREAM, 'plant',
          'redundant stations and mpc (real time)', '[t_s, first_flow_index, n_flows]', '-',
          'The plant took setpoints of flows first..first+n-1 for sample t_k, sent at once '
          'on arrival; layout.dim[1].label = "from=<node>" names their publisher. A standby '
          'whose partner\'s answer reached the plant but not itself sees it here, and does '
          'not take that sample over. Published only while someone subscribes.', CONTROL),
    Topic(MPC_DIAGNOSTICS, FLOAT64_MULTI_ARRAY, STREAM, 'mpc', 'recorder, people',
          '[t_s, solve_time_s, success, iterations, cost, fallback_used, '
          'consecutive_failures]', 's, -', 'Per-sample MPC solver diagnostics.'),
    Topic(MPC_ESTIMATE, FLOAT64_MULTI_ARRAY, STREAM, 'mpc', 'recorder, people',
          '[t_s, h1_hat..hN_hat, d1_hat..dN_hat, h1_var..hN_var, d1_var..dN_var, e1..eN, '
          'q0_bound..qN_bound]', 'm, kg/min, m^2, (kg/min)^2',
          'The offset-free MPC\'s estimate at t_k (tank_mpc.estimator): estimated levels, '
          'unmeasured outflow per tank (a leak is positive), the diagonal of the Kalman '
          'covariance, the innovation (measured minus predicted level) and the upper bound '
          'of each flow the MPC used (the conditions\' maximum or the estimated capacity of '
          'an unmeasured plug).'),
    Topic(MPC_STATUS, STRING, LATCHED, 'mpc', 'supervisor', '"ok" or "failed: <reason>"', '-',
          'MPC health: "failed" after too many failed solves in a row; the supervisor '
          'then switches to its fallback SRC structure.'),
    Topic(CMD_STRUCTURE, STRING, STREAM, 'people, scripts', 'supervisor', 'structure name',
          '-', 'Switch the active structure (bumpless) at the next sample.'),
    Topic(CMD_FLOW_MAX, FLOAT64_MULTI_ARRAY, STREAM, 'people, scripts', 'supervisor',
          '[flow_index, maximum] or [flow_index, maximum, measured]', 'kg/min',
          'A plug: the maximum of flow q_index (0..N); measured 1 (default: the operator '
          'knows it, the conditions carry it) or 0 (the plant alone).', OPERATOR),
    Topic(CMD_LEAK, FLOAT64_MULTI_ARRAY, STREAM, 'people, scripts', 'supervisor',
          '[tank, leak]', 'kg/min', 'An unmeasured leak out of tank 1..N (0: closed).',
          TRUTH),
    Topic(CMD_SENSOR, STRING, STREAM, 'people, scripts', 'supervisor',
          '"TANK MODE [VALUE]", e.g. "2 stuck 0.0"', 'm',
          'A level transmitter fault (the plant alone: the controllers must find it): mode '
          'ok, lost, frozen, stuck (reads VALUE m) or spike (one reading off by VALUE m).',
          TRUTH),
    Topic(CMD_TPM_SETPOINT, FLOAT64, STREAM, 'people, scripts', 'supervisor', 'data',
          'kg/min', 'Throughput setpoint.'),
    Topic(CMD_LEVEL_SETPOINT, FLOAT64_MULTI_ARRAY, STREAM, 'people, scripts', 'supervisor',
          '[tank, setpoint]', 'm', 'Level setpoint of tank 1..N.'),
    Topic(CMD_START, EMPTY, LATCHED, 'start script', 'plant', '-', '-',
          'Start a plant that was started with autostart:=false.'),
    Topic(CMD_DRIVE, STRING, STREAM, 'people, scripts', 'stations, mpc', 'node name',
          '-', 'Hand a redundant pair\'s valves to this member (e.g. src_tank_2 after it came '
          'back as standby): its partner stops driving, it takes over within takeover_s.',
          OPERATOR),
    Topic(COMMAND_LOG, STRING, LATCHED_STREAM, 'supervisor, alarms',
          'alarms, recorder, people, tools',
          'JSON {"topic", "accepted", "text", "last_t_s"}', 's',
          'Every command the supervisor (and the alarm node: alarm commands) received, as it '
          'judged it: accepted ("text" says what it does; a supervisor command applies at the '
          'sample after "last_t_s", the last it had, null before the first) or refused '
          '("text" says why; nothing changed).'),
    Topic(FALLBACK, STRING, LATCHED, 'supervisor', 'alarms, recorder, people',
          'JSON {"t_s", "structure", "reason"}', 's',
          'The supervisor fell back from the MPC: to "structure", from the sample "t_s" on, '
          'and why.'),
    Topic(CMD_ALARM, STRING, STREAM, 'people, scripts', 'alarms',
          '"VERB ALARM [MINUTES] by NAME", e.g. "ack all by ana"', 'min',
          'An alarm command (tank_alarms.commands): ack, shelve (MINUTES of line time), '
          'unshelve, out_of_service, in_service; who sends it is logged.', OPERATOR),
    Topic(ALARMS_ACTIVE, STRING, LATCHED, 'alarms', 'people, foxglove',
          'JSON {"t_s", "alarms": [{"id", "kind", "tank", "priority", "state", '
          '"since_t_min", "text"}]}', 's, min',
          'The operator\'s alarm list: every alarm not normal, the most urgent first, as of '
          'the sample "t_s" (null before the first): published on every change and every '
          'sample judged.'),
    Topic(ALARM_EVENTS, STRING, LATCHED_STREAM, 'alarms', 'recorder, people',
          'JSON {"t_min", "id", "kind", "tank", "priority", "state", "text", "by"}', 'min',
          'Every state change of an alarm (ISA-18.2 states: an annunciation is the entry into '
          '"unacknowledged"), with who caused it ("by": an operator, or null).'),
    Topic(DIAGNOSTICS, DIAGNOSTIC_ARRAY, STREAM, 'every node', 'supervisor, people',
          'one status: name = node, level, message, values', '-',
          'Heartbeat and state of each node, on the wall clock at the period the line\'s pace '
          'gives (0.05 s at x60 to 1 s at x1; 0.5 s in lockstep), named in its value '
          'heartbeat_period_s.'),
    Topic(PACE, FLOAT64_MULTI_ARRAY, LATCHED, 'plant',
          'plant, supervisor, stations, mpc, foxglove_bridge (their heartbeats)',
          ', '.join(PACE_FIELDS), 's, -',
          'The plant\'s pace: the sample period and the simulation speed (0: lockstep); '
          'every node beats at the period it gives. Republished when the speed changes.'),
    Topic(HEALTH, DIAGNOSTIC_ARRAY, LATCHED, 'supervisor', 'start script, people',
          'one status per expected node: OK / WARN / ERROR / STALE', '-',
          'The line\'s health: every expected node and its state (stale heartbeat, samples '
          'not answered); published on every change.'),
)


#: The plant's truth: no controller (station, MPC) subscribes to these.
TRUTH_TOPICS: Tuple[str, ...] = tuple(t.name for t in TOPICS if t.knows == TRUTH)


def find_topic(name: str) -> Topic:
    """The contract's entry for topic ``name`` (a demand topic: its pattern's entry)."""
    for topic in TOPICS:
        if topic.name == name:
            return topic
    if is_tank_topic(name):
        return find_topic(TANK_DEMAND_PATTERN)
    raise KeyError(f'{name} is not in the topic contract')


#: Units that end a field name; a record's CSV column is the field without its unit.
FIELD_UNITS = ('_kg_min', '_m', '_s')


def column_name(field: str) -> str:
    """A contract field as a record column: ``h1_m`` -> ``h1``, ``q0_max_kg_min`` -> ``q0_max``."""
    for unit in FIELD_UNITS:
        if field.endswith(unit):
            return field[:-len(unit)]
    return field


def topic_table_markdown() -> str:
    """The contract as a Markdown table (docs/topics.md)."""
    lines = ['| topic | type | QoS | publishers | subscribers | layout | units | knows | '
             'meaning |',
             '|---|---|---|---|---|---|---|---|---|']
    for t in TOPICS:
        lines.append(f'| `{t.name}` | `{t.type}` | {t.qos} | {t.publishers} | '
                     f'{t.subscribers} | `{t.layout}` | {t.units} | {t.knows} | '
                     f'{t.description} |')
    return '\n'.join(lines) + '\n'
