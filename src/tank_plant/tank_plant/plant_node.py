"""Plant node: the tanks in series (tank_plant.model) behind the topic contract.

``ros2 run tank_plant plant_node --ros-args -p mode:=lockstep``

Each sample ``k`` it publishes ``/clock`` (t_k), the levels its sensors read at t_k (the
true levels plus ``noise_m`` noise, tank_plant.model.LevelNoise, and the transmitters' faults,
tank_plant.sensors, each reading with its quality; the true levels on their own plant-only
topic) and the flows delivered over the previous interval; it then integrates
over [t_k, t_k + dt) with the flow setpoints and the disturbances stamped t_k: the true flow
maxima (measured and unmeasured plugs), leaks and transmitter faults, from the supervisor's
plant-only topic.
The conditions (what the controllers are told) only say that the sample is complete.

When it steps is the pure :class:`tank_plant.step_gate.StepGate`'s decision:

* ``lockstep``: it advances only when the conditions and a setpoint for every flow of
  sample k are in, so a run is deterministic and as fast as the nodes answer. If they do not
  answer within ``lockstep_timeout_s`` of wall time, it logs which node is missing and exits
  with status 3.
* ``realtime``: it advances every ``dt_s / speed`` wall seconds. A sample's answers normally
  arrive well before the tick; a late one is waited for until the next tick at most, then
  the plant steps with the newest conditions and the last setpoints (the pace holds).

``backend`` says what the tanks are: ``sim`` (the default), the model above; ``opcua``, a
PLC at ``endpoint`` (docs/plant_io.md): each sample the node reads the PLC's levels, their
status codes and the delivered flows, publishes them as it publishes the model's, and writes
the setpoints; samples and stamps follow the PLC's own clock (its SimTime: the line runs in
real time at the PLC's pace). The rules are tank_plant.plc_io's, the session
tank_plant.plc_client's; a lost link is an ERROR on /diagnostics within two samples, the
stations hold as for a dead plant, and the link reconnects with backoff. The PLC plays the
physical disturbances itself: the supervisor's plant-only topic is not forwarded to it.
"""
from __future__ import annotations

import os
import sys
import time
from typing import Optional

from rclpy.clock import Clock as RosClock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Empty, Float64MultiArray, String

from tank_msgs_py import checkpoint, codec, contract
from tank_msgs_py.param_table import DOUBLE_ARRAY, LINE_PARAMETERS, Param, STATE_FILE
from tank_msgs_py.ros_diagnostics import Heartbeat
from tank_msgs_py.ros_main import NodeExit, run_node
from tank_msgs_py.ros_messages import array_msg, subscribe_validated
from tank_msgs_py.ros_params import declare_parameters, ParameterError
from tank_msgs_py.ros_qos import topic_qos
from tank_plant.model import LevelNoise, LineParams
from tank_plant.plant_loop import PlantLoop, Reading
from tank_plant.plc_client import CONNECTED, FAILED, PlcLink
from tank_plant.plc_io import (ACTIVE, CredentialsError, PLC_SAFE, plc_credentials, plc_poll_s,
                               PlcFeed, PlcRead)
from tank_plant.scenario import Disturbances
from tank_plant.sensors import SensorFault
from tank_plant.step_gate import LOCKSTEP, MODES, REALTIME, Step, StepGate, Timeout
from tank_plant.tag_map import load_tag_map, TagMapError

EXIT_LOCKSTEP_TIMEOUT = 3
_STARTED = 'it only says how the plant starts'
_WIRED = 'the PLC session is set up with it'
SIM, OPCUA = 'sim', 'opcua'
BACKENDS = (SIM, OPCUA)

PARAMETERS = LINE_PARAMETERS + (
    Param('initial_levels_m', [], 'Initial levels [m] (empty: nominal 4 m)', (0.0, 1e3),
          array_type=DOUBLE_ARRAY, read_only=True, why_fixed=_STARTED),
    Param('initial_flows_kg_min', [], 'Flows before the first sample [kg/min] (empty: 4500)',
          (0.0, 1e7), array_type=DOUBLE_ARRAY, read_only=True, why_fixed=_STARTED),
    Param('mode', LOCKSTEP, 'Advance on answers (lockstep) or on the wall clock (realtime)',
          choices=MODES, read_only=True,
          why_fixed='the nodes of the line wait (lockstep) or time out (realtime) by it'),
    Param('speed', 1.0, 'Real-time mode: simulated seconds per wall second (changeable while '
          'running: the next sample comes at the new pace)', (0.01, 10000.0)),
    Param('duration_min', 0.0, 'Stop advancing after this many simulated minutes (0: never; '
          'changeable while running: a plant holding at its end continues to the new one)',
          (0.0, 1e7)),
    Param('lockstep_timeout_s', 10.0, 'Lockstep: wall seconds to wait for a sample\'s answers',
          (0.1, 3600.0), read_only=True, why_fixed='the lockstep watch is set up with it'),
    Param('autostart', True, 'Start at once; if false, wait for /tank_line/cmd/start',
          read_only=True, why_fixed=_STARTED),
    Param('command_timeout_samples', 3, 'Samples a flow may go without a fresh setpoint '
          'before its fail action (changeable while running)', (1, 100000)),
    Param('fail_flows_kg_min', [], 'Fail action per flow after the command timeout [kg/min] '
          '(empty: hold the last setpoint)', (0.0, 1e7), array_type=DOUBLE_ARRAY,
          read_only=True, why_fixed='the valves\' fail actions are configured at start'),
    Param('noise_m', 0.0, 'Level measurement noise sigma [m] (0: the sensors read the true '
          'levels)', (0.0, 10.0), read_only=True),
    Param('seed', 0, 'Seed of the level measurement noise', (0, 2 ** 31 - 1), read_only=True),
    STATE_FILE,
    Param('backend', SIM, 'What the tanks are: the model (sim) or a PLC over OPC UA (opcua, '
          'docs/plant_io.md)', choices=BACKENDS, read_only=True, why_fixed=_STARTED),
    Param('endpoint', '', 'opcua: the PLC\'s endpoint, opc.tcp://HOST:PORT', read_only=True,
          why_fixed=_WIRED),
    Param('pki_dir', '', 'opcua: the node\'s certificate and key in DIR/own/ (made on first '
          'start; the PLC must trust DIR/own/cert.der)', read_only=True, why_fixed=_WIRED),
    Param('tag_map', '', 'opcua: the tag map, line signal to NodeId (empty: the PLC '
          'simulator\'s, config/plc_tags.yaml)', read_only=True, why_fixed=_WIRED),
    Param('credentials_file', '', 'opcua: YAML {user: NAME, password: SECRET} (empty: '
          'TANK_PLC_USER and TANK_PLC_PASSWORD from the environment)', read_only=True,
          why_fixed=_WIRED),
)


class LockstepTimeout(NodeExit):
    status = EXIT_LOCKSTEP_TIMEOUT


class PlantNode(Node):

    def __init__(self, node_name: str = 'plant', **node_options):
        super().__init__(node_name, **node_options)
        p = declare_parameters(self, PARAMETERS, {
            'speed': self.set_speed, 'command_timeout_samples': self.set_command_timeout,
            'duration_min': self.set_duration})
        self.params = LineParams.from_parameters(p)
        n = self.params.n_tanks
        flows = p['initial_flows_kg_min'] or self.params.nominal_flows()
        if len(flows) != n + 1:
            raise ParameterError(f'initial_flows_kg_min needs {n + 1} values, got {len(flows)}')
        self.limits = codec.LineLimits.of(self.params)
        self.dt_s = p['dt_s']
        #: The per-sample rule: readings, then a step with the sample's disturbances (pure).
        self.loop = PlantLoop(self.params, self.dt_s, LevelNoise(p['noise_m'], p['seed']),
                              p['initial_levels_m'] or None, flows)
        self.backend = p['backend']
        #: The PLC's session (backend opcua, connect_plc), else None: the model is the plant.
        self.plc = None
        # Against a PLC the line runs on the PLC's clock: real time at its pace.
        self.mode = REALTIME if self.backend == OPCUA else p['mode']
        self.duration_min = p['duration_min']
        self.plc_maxima = tuple(self.loop.applied_maxima)
        self.gate = StepGate(self.params.n_flows, self.mode, list(self.loop.applied),
                             p['lockstep_timeout_s'], p['command_timeout_samples'],
                             p['fail_flows_kg_min'])
        self.last_step = None
        self.started = False
        self.finished = False
        self.state_file = p['state_file']
        # Against a PLC the tanks' state is the PLC's own (it keeps it across its restart).
        saved = checkpoint.load(self.state_file) if self.backend == SIM else None
        if saved is not None:
            # The tanks are the physical process: a restarted plant continues from the state
            # it last published, it does not jump back to nominal.
            self.loop.restore(saved)
            self.gate.last_setpoints = [float(q) for q in saved['last_setpoints']]
            self.gate.stale_samples = [int(x) for x in saved['stale_samples']]
            self.gate.conflicting_samples = [int(x) for x in saved.get(
                'conflicting_samples', self.gate.conflicting_samples)]
            self.gate.resume_at(self.t_s)
            self.get_logger().warning(f'plant: continuing from {self.state_file} at '
                                      f't = {self.t_s:g} s')

        self.pub_clock = self.create_publisher(Clock, contract.CLOCK_TOPIC,
                                               topic_qos(contract.CLOCK_TOPIC))
        self.pub_levels = self.create_publisher(Float64MultiArray, contract.LEVELS,
                                                topic_qos(contract.LEVELS))
        self.pub_true_levels = self.create_publisher(Float64MultiArray, contract.TRUE_LEVELS,
                                                     topic_qos(contract.TRUE_LEVELS))
        self.pub_applied = self.create_publisher(Float64MultiArray, contract.APPLIED_FLOWS,
                                                 topic_qos(contract.APPLIED_FLOWS))
        self.pub_events = self.create_publisher(String, contract.EVENTS,
                                                topic_qos(contract.EVENTS))
        self.pub_maxima = self.create_publisher(Float64MultiArray, contract.APPLIED_MAXIMA,
                                                topic_qos(contract.APPLIED_MAXIMA))
        subscribe_validated(self, Float64MultiArray, contract.CONDITIONS,
                            lambda d: codec.unpack_conditions(d, self.limits),
                            lambda stamped: self.gate.add_conditions(*stamped), self.try_step)
        subscribe_validated(self, Float64MultiArray, contract.DISTURBANCES,
                            lambda d: codec.unpack_disturbances(d, self.limits),
                            lambda d: self.gate.add_disturbances(d.t_s, d), self.try_step)
        self.pub_receipts = self.create_publisher(Float64MultiArray, contract.SETPOINT_RECEIPTS,
                                                  topic_qos(contract.SETPOINT_RECEIPTS))
        subscribe_validated(self, Float64MultiArray, contract.FLOW_SETPOINTS,
                            lambda d: codec.unpack_setpoints(d, self.limits),
                            lambda v, labels: self.take_setpoints(*v, codec.publisher_of(labels)),
                            self.try_step, with_labels=True)
        self.create_subscription(Empty, contract.CMD_START, lambda _msg: self.start(),
                                 topic_qos(contract.CMD_START))
        # Wall-clock timers: with use_sim_time the node's clock is the /clock we publish,
        # which only moves when we step.
        self.wall_clock = RosClock(clock_type=ClockType.STEADY_TIME)
        self.period_s = self.dt_s / p['speed']
        self.realtime_timer = None
        if self.mode == LOCKSTEP:
            self.create_timer(min(0.05, p['lockstep_timeout_s'] / 4), self.try_step,
                              clock=self.wall_clock)
        self.get_logger().info(
            f'plant: {n} tanks, dt {self.dt_s:g} s, {self.mode}'
            + (f' x{p["speed"]:g}' if self.mode == REALTIME else '')
            + (', waiting for start' if not p['autostart'] else ''))
        # The line's pace, latched: every node's heartbeat follows it (contract.PACE).
        self.pub_pace = self.create_publisher(Float64MultiArray, contract.PACE,
                                              topic_qos(contract.PACE))
        self.publish_pace(p['speed'])
        if self.backend == OPCUA:
            self.connect_plc(p)
        self.heartbeat = Heartbeat(self, self.state)
        if p['autostart']:
            self.start()

    def connect_plc(self, p) -> None:
        """The OPC UA backend: the session's thread, and a timer that takes its reads."""
        if not p['endpoint'].startswith('opc.tcp://'):
            raise ParameterError(f"backend opcua needs endpoint:=opc.tcp://HOST:PORT, got "
                                 f"{p['endpoint']!r}")
        if not p['pki_dir']:
            raise ParameterError('backend opcua needs pki_dir:=DIR (the node\'s certificate '
                                 'and key in DIR/own/, made on first start)')
        #: Which read of the PLC is which sample (pure: the link, the return hold, the clock).
        self.plc_feed = PlcFeed(self.dt_s, self.period_s)
        poll_s = plc_poll_s(self.period_s)
        try:
            user, password = plc_credentials(p['credentials_file'], os.environ)
            self.plc = PlcLink(p['endpoint'], load_tag_map(p['tag_map']), self.params.n_tanks,
                               p['pki_dir'], user, password, poll_s)
        except (CredentialsError, TagMapError, OSError) as exc:
            raise ParameterError(str(exc)) from None
        self.plc_timer = self.create_timer(poll_s, self.on_plc_poll,
                                           clock=self.wall_clock)
        self.get_logger().info(f'plant: I/O of a PLC at {p["endpoint"]} (OPC UA, '
                               f'Basic256Sha256 SignAndEncrypt, user {user or "anonymous"})')
        self.plc.start()

    def destroy_node(self):
        if self.plc is not None:
            self.plc.stop()
        return super().destroy_node()

    def state(self):
        """Heartbeat: WARN while a flow runs on an old setpoint, ERROR past the timeout."""
        step = self.last_step
        values = {'t_s': self.t_s, 'stale_setpoint_samples': list(self.gate.stale_samples),
                  'conflicting_setpoint_samples': list(self.gate.conflicting_samples)}
        if self.plc is not None:
            feed = self.plc_feed
            watch = feed.watch
            values.update(plc_link=watch.state, plc_mode=str(feed.mode),
                          plc_losses=watch.losses, plc_skipped_samples=feed.sampler.skipped)
            if watch.state != ACTIVE:
                # Never connected yet: the line waits for it; connected once and lost: a
                # fault, as a dead node is (docs/plant_io.md).
                return (contract.ERROR if watch.losses else contract.WARN,
                        f'PLC {watch.state}: {watch.reason}', values)
            if self.plc.refused:
                # The PLC does not take the line's setpoints: the line is not in control.
                return contract.ERROR, self.plc.refused, values
            if feed.mode == PLC_SAFE:
                return contract.WARN, 'PLC in its safe state (watchdog)', values
        if step is not None and step.timed_out_flows:
            return contract.ERROR, f'command timeout on q{list(step.timed_out_flows)}', values
        if step is not None and step.late_flows:
            return contract.WARN, f'no fresh setpoint for q{list(step.late_flows)}', values
        return contract.OK, 'running' if self.started else 'waiting for start', values

    @property
    def t_s(self) -> float:
        return self.k * self.dt_s

    @property
    def k(self) -> int:
        """The sample published last (the model's next to publish: the same index)."""
        if self.plc is None:
            return self.loop.k
        return self.plc_feed.sampler.k or 0

    @property
    def dt_min(self) -> float:
        return self.loop.dt_min

    def start(self) -> None:
        if not self.started:
            self.started = True
            if self.plc is not None:
                return      # the PLC's clock makes the samples (on_plc_poll)
            if self.mode == REALTIME:
                # Created at the start, so the first step comes one period after sample 0.
                self.realtime_timer = self.create_timer(self.period_s, self.on_realtime_tick,
                                                        clock=self.wall_clock)
            self.publish_sample()

    def set_speed(self, speed: float) -> None:
        """Parameter ``speed`` changed: the next sample comes one new period after the last."""
        if self.plc is not None:
            raise ValueError('the PLC\'s clock sets the pace (its own speed)')
        if self.mode != REALTIME:
            raise ValueError('the plant runs in lockstep, as fast as the answers come; speed '
                             'paces real time only')
        self.period_s = self.dt_s / speed
        if self.realtime_timer is not None:
            self.realtime_timer.timer_period_ns = int(round(self.period_s * 1e9))
        self.publish_pace(speed)
        self.get_logger().info(f'plant: speed x{speed:g} (a sample every {self.period_s:g} s)')

    def publish_pace(self, speed: float) -> None:
        """The pace on contract.PACE: dt and the speed (LOCKSTEP_SPEED in lockstep)."""
        speed = speed if self.mode == REALTIME else contract.LOCKSTEP_SPEED
        self.pub_pace.publish(array_msg(codec.pack_pace(self.dt_s, speed), contract.PACE_FIELDS))

    def set_duration(self, minutes: float) -> None:
        """Parameter ``duration_min`` changed: hold at the new end; continue if holding before it.

        A plant holding at its end has published its last sample and the answers to it are
        in; continuing steps on those answers, so a run held, changed (e.g. a station
        retuned) and continued is the same as one that ran on with the change at that sample.
        """
        now_min = self.k * self.dt_min
        if minutes and minutes < now_min - 1e-9:
            raise ValueError(f'the line is already at {now_min:g} min')
        self.duration_min = minutes
        if self.finished and (not minutes or now_min < minutes - 1e-9):
            self.finished = False
            self.get_logger().info(f'plant: continuing from {now_min:g} min to '
                                   + (f'{minutes:g} min' if minutes else 'no end'))
            self.gate.sample_published(self.t_s, time.monotonic())

    def set_command_timeout(self, samples: int) -> None:
        """Parameter ``command_timeout_samples`` changed: counted from the next sample on."""
        self.gate.command_timeout_samples = int(samples)

    def publish_sample(self, reading: Optional[Reading] = None) -> None:
        """Sample k: the model's reading (or the PLC's, ``reading``) on the line's topics."""
        reading = reading or self.loop.reading()
        t_s = reading.t_s
        clock = Clock()
        clock.clock.sec = int(t_s)
        clock.clock.nanosec = int(round((t_s - int(t_s)) * 1e9))
        self.pub_clock.publish(clock)
        n = self.params.n_tanks
        self.pub_levels.publish(array_msg(codec.pack_readings(t_s, reading.measured_m,
                                                              reading.qualities),
                                          contract.levels_fields(n)))
        self.pub_true_levels.publish(array_msg(codec.pack_levels(t_s, reading.true_m),
                                               contract.true_levels_fields(n)))
        self.pub_applied.publish(array_msg(codec.pack_flows(t_s, reading.applied_kg_min),
                                           contract.flows_fields(n)))
        self.pub_maxima.publish(array_msg(codec.pack_flows(t_s, reading.applied_maxima_kg_min),
                                          contract.maxima_fields(n)))
        if self.state_file and self.plc is None:
            checkpoint.save(self.state_file, dict(
                self.loop.state(), last_setpoints=self.gate.last_setpoints,
                stale_samples=self.gate.stale_samples,
                conflicting_samples=self.gate.conflicting_samples))
        if self.duration_min and self.k * self.dt_min >= self.duration_min - 1e-9:
            self.finished = True
            self.get_logger().info(f'plant: reached {self.duration_min:g} min, holding')
        else:
            self.gate.sample_published(t_s, time.monotonic())

    # --- stepping -------------------------------------------------------------------------

    def take_setpoints(self, t_s: float, first: int, flows, publisher: str) -> None:
        """Setpoints arrived: to the gate, and a receipt at once to the redundant pairs
        (a standby whose partner's answer reached us but not itself does not take over).
        Only for the current sample: not one the gate dropped as past, nor one stamped
        ahead of the line (e.g. by hand)."""
        taken = self.gate.add_setpoints(t_s, first, flows, publisher)
        if taken and codec.stamp_key(t_s) <= codec.stamp_key(self.t_s) and \
                self.pub_receipts.get_subscription_count() > 0:
            self.pub_receipts.publish(array_msg(codec.pack_receipt(t_s, first, len(flows)),
                                                contract.RECEIPT_FIELDS,
                                                received_from=publisher))

    def on_realtime_tick(self) -> None:
        self.gate.tick()
        self.try_step()

    def try_step(self) -> None:
        decision = self.gate.poll(time.monotonic())
        if isinstance(decision, Timeout):
            raise LockstepTimeout(decision.message)
        if isinstance(decision, Step):
            if decision.timed_out_flows and (self.last_step is None or set(
                    decision.timed_out_flows) - set(self.last_step.timed_out_flows)):
                self.get_logger().error(
                    f'command timeout at t = {self.t_s:g} s: no setpoint of '
                    f'q{list(decision.timed_out_flows)} for more than '
                    f'{self.gate.command_timeout_samples} samples: fail action '
                    f'{"hold last" if self.gate.fail_flows is None else "safe value"}')
            elif decision.late_flows:
                self.get_logger().warning(
                    f'realtime: answers for t = {self.t_s:g} s late by a sample (no setpoint '
                    f'of {list(decision.late_flows)}): stepping with the newest values',
                    throttle_duration_sec=10.0)
            for j, publishers in decision.conflicts:
                names = ', '.join(p or '(unnamed)' for p in publishers)
                self.get_logger().error(
                    f'split brain at t = {self.t_s:g} s: setpoints of q{j} from {names} (the '
                    f'newest is used; {self.gate.conflicting_samples[j]} such samples)',
                    throttle_duration_sec=1.0)
            self.last_step = decision
            self.advance(decision)

    def advance(self, decision: Step) -> None:
        d = decision.disturbances
        if self.plc is not None:
            # The PLC integrates; the scenario's maxima are what the recording shows.
            if d is not None:
                self.plc_maxima = tuple(d.flow_maxima)
            self.plc.write(decision.setpoints)
            return
        disturbances = None if d is None else Disturbances(
            tuple(d.flow_maxima), tuple(d.leaks_kg_min),
            tuple(SensorFault(m, v) for m, v in d.sensor_faults))
        result = self.loop.step(decision.setpoints, disturbances)
        for event in result.events:
            text = codec.pack_event(event.t_min, event.tank, event.kind)
            self.get_logger().warning(f'plant event: {text}')
            self.pub_events.publish(String(data=text))
        self.publish_sample()

    # --- the OPC UA backend -----------------------------------------------------------------

    def on_plc_poll(self) -> None:
        """The link's news: its events, and the newest read (a sample when tank_plant.plc_io's
        PlcFeed says one is due)."""
        for kind, text in self.plc.take_events():
            self.on_plc_event(kind, text)
        act = self.plc_feed.poll(self.plc.take_read(), time.monotonic(), self.plc.writes,
                                 self.started and not self.finished)
        if act.lost:
            self.get_logger().error(f'plant: PLC lost: {act.lost}')
        if act.back:
            # Back after a loss: the setpoints held before it, at once (bumpless; a PLC
            # that rebooted waits in its safe state for them).
            self.plc.write(self.gate.last_setpoints)
            self.get_logger().warning(f'plant: PLC back at t = {act.read.sim_time_s:g} s (the '
                                      f'samples its clock passed meanwhile are skipped)')
        # (rclpy fixes a log call's severity: one call per severity.)
        if act.entered_safe:
            self.get_logger().warning(f'plant: the PLC is in its safe state at t = '
                                      f'{act.read.sim_time_s:g} s')
        elif act.left_safe:
            self.get_logger().info(f'plant: the PLC is in mode {act.read.mode} at t = '
                                   f'{act.read.sim_time_s:g} s')
        if act.sample is not None:
            self.plc_sample(act.sample, act.read)

    def on_plc_event(self, kind: str, text: str) -> None:
        if kind == FAILED:
            if self.plc_feed.watch.failed(text):
                self.get_logger().error(f'plant: PLC lost: {text}')
            else:
                self.get_logger().warning(f'plant: PLC not reachable: {text}',
                                          throttle_duration_sec=5.0)
        elif kind == CONNECTED:
            self.get_logger().info(f'plant: PLC {text}')
            speed = self.plc.info.get('speed')
            if isinstance(speed, (int, float)) and speed > 0:
                self.period_s = self.dt_s / float(speed)
                self.plc_feed.watch.sample_period_s = self.period_s
                self.publish_pace(float(speed))
                self.plc.poll_s = plc_poll_s(self.period_s)
                self.plc_timer.timer_period_ns = int(self.plc.poll_s * 1e9)
        else:
            self.get_logger().error(f'plant: {text}', throttle_duration_sec=1.0)

    def plc_sample(self, k: int, read: PlcRead) -> None:
        """Sample k is due on the PLC's clock: the previous one's step first (forced with
        the newest setpoints if its answers are not all in: the pace holds), then publish."""
        forced = self.gate.t_s is not None
        if forced:
            self.gate.tick()
            self.try_step()
        self.publish_sample(Reading(k * self.dt_s, read.levels_m, read.known_levels_m,
                                    read.delivered_kg_min, self.plc_maxima, read.qualities))
        if not forced:
            # A forced step's tick is already this sample's (tank_plant.step_gate).
            self.gate.tick()


def main(args=None):
    return run_node(PlantNode, args, 'plant_node')


if __name__ == '__main__':
    sys.exit(main())
