"""Plant node: the tanks in series (tank_plant.model) behind the topic contract.

``ros2 run tank_plant plant_node --ros-args -p mode:=lockstep``

Each sample ``k`` it publishes ``/clock`` (t_k), the levels h(t_k) and the flows delivered
over the previous interval; it then integrates over [t_k, t_k + dt) with the flow setpoints
and the conditions (flow maxima) stamped t_k.

* ``lockstep``: it advances only when the conditions and a setpoint for every flow of
  sample k are in, so a run is deterministic and as fast as the nodes answer. If they do not
  answer within ``lockstep_timeout_s`` of wall time, it logs which node is missing and exits
  with status 3.
* ``realtime``: it advances every ``dt_s / speed`` wall seconds. A sample's answers normally
  arrive well before the tick; a late one is waited for until the next tick at most, then
  the plant steps with the newest conditions and the last setpoints (the pace holds).
"""
from __future__ import annotations

import json
import sys
import time

from rclpy.clock import Clock as RosClock, ClockType
from rclpy.node import Node
from rcl_interfaces.msg import ParameterType
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Empty, Float64MultiArray, String

from tank_msgs_py import codec, contract
from tank_msgs_py.ros import (array_msg, declare_parameters, NodeExit, Param, ParameterError,
                              run_node, topic_qos)
from tank_plant.model import LineParams, TankLine, TANK_HEIGHT_M

EXIT_LOCKSTEP_TIMEOUT = 3

PARAMETERS = (
    Param('n_tanks', 3, 'Number of tanks N in series', (1, 50)),
    Param('areas_m2', [], 'Bottom area of each tank [m^2] (empty: pi*4^2 each)', (1e-3, 1e6),
          array_type=ParameterType.PARAMETER_DOUBLE_ARRAY),
    Param('heights_m', [], f'Height of each tank [m] (empty: {TANK_HEIGHT_M:g} each)',
          (1e-3, 1e3), array_type=ParameterType.PARAMETER_DOUBLE_ARRAY),
    Param('initial_levels_m', [], 'Initial levels [m] (empty: nominal 4 m)', (0.0, 1e3),
          array_type=ParameterType.PARAMETER_DOUBLE_ARRAY),
    Param('initial_flows_kg_min', [], 'Flows before the first sample [kg/min] (empty: 4500)',
          (0.0, 9000.0), array_type=ParameterType.PARAMETER_DOUBLE_ARRAY),
    Param('dt_s', 10.0, 'Sample time [s] of simulated time', (0.01, 3600.0)),
    Param('mode', 'lockstep', 'Advance on answers (lockstep) or on the wall clock (realtime)',
          choices=('lockstep', 'realtime')),
    Param('speed', 1.0, 'Real-time mode: simulated seconds per wall second', (0.01, 10000.0)),
    Param('duration_min', 0.0, 'Stop advancing after this many simulated minutes (0: never)',
          (0.0, 1e7)),
    Param('lockstep_timeout_s', 10.0, 'Lockstep: wall seconds to wait for a sample\'s answers',
          (0.1, 3600.0)),
    Param('autostart', True, 'Start at once; if false, wait for /tank_line/cmd/start'),
)


class LockstepTimeout(NodeExit):
    status = EXIT_LOCKSTEP_TIMEOUT


class PlantNode(Node):

    def __init__(self):
        super().__init__('plant')
        p = declare_parameters(self, PARAMETERS)
        n = p['n_tanks']
        self.params = LineParams(n_tanks=n, areas_m2=tuple(p['areas_m2']) or None,
                                 heights_m=tuple(p['heights_m']) or None)
        self.plant = TankLine(self.params, p['initial_levels_m'] or None)
        flows = p['initial_flows_kg_min'] or self.params.nominal_flows()
        if len(flows) != n + 1:
            raise ParameterError(f'initial_flows_kg_min needs {n + 1} values, got {len(flows)}')
        self.limits = codec.LineLimits(n, self.params.q_max_kg_min, self.params.heights_m)
        self.applied = [float(q) for q in flows]
        self.dt_s = p['dt_s']
        self.mode = p['mode']
        self.duration_min = p['duration_min']
        self.timeout_s = p['lockstep_timeout_s']
        self.k = 0
        self.started = False
        self.finished = False
        self.setpoints = {}       # stamp key -> {flow index: value}
        self.conditions = {}      # stamp key -> ConditionsMsg
        self.last_setpoints = list(self.applied)
        self.waiting_since = None
        self.step_due = False     # real time: the wall clock asked for a step

        self.pub_clock = self.create_publisher(Clock, contract.CLOCK_TOPIC,
                                               topic_qos(contract.CLOCK_TOPIC))
        self.pub_levels = self.create_publisher(Float64MultiArray, contract.LEVELS,
                                                topic_qos(contract.LEVELS))
        self.pub_applied = self.create_publisher(Float64MultiArray, contract.APPLIED_FLOWS,
                                                 topic_qos(contract.APPLIED_FLOWS))
        self.pub_events = self.create_publisher(String, contract.EVENTS,
                                                topic_qos(contract.EVENTS))
        self.pub_maxima = self.create_publisher(Float64MultiArray, contract.APPLIED_MAXIMA,
                                                topic_qos(contract.APPLIED_MAXIMA))
        self.applied_maxima = list(self.plant.flow_maxima_kg_min)
        self.create_subscription(Float64MultiArray, contract.CONDITIONS, self.on_conditions,
                                 topic_qos(contract.CONDITIONS))
        self.create_subscription(Float64MultiArray, contract.FLOW_SETPOINTS, self.on_setpoints,
                                 topic_qos(contract.FLOW_SETPOINTS))
        self.create_subscription(Empty, contract.CMD_START, lambda _msg: self.start(),
                                 topic_qos(contract.CMD_START))
        # Wall-clock timers: with use_sim_time the node's clock is the /clock we publish,
        # which only moves when we step.
        self.wall_clock = RosClock(clock_type=ClockType.STEADY_TIME)
        self.period_s = self.dt_s / p['speed']
        if self.mode == 'lockstep':
            self.create_timer(min(0.05, self.timeout_s / 4), self.on_watchdog,
                              clock=self.wall_clock)
        self.get_logger().info(
            f'plant: {n} tanks, dt {self.dt_s:g} s, {self.mode}'
            + (f' x{p["speed"]:g}' if self.mode == 'realtime' else '')
            + (', waiting for start' if not p['autostart'] else ''))
        if p['autostart']:
            self.start()

    @property
    def t_s(self) -> float:
        return self.k * self.dt_s

    @property
    def dt_min(self) -> float:
        return self.dt_s / 60.0

    def start(self) -> None:
        if not self.started:
            self.started = True
            if self.mode == 'realtime':
                # Created at the start, so the first step comes one period after sample 0.
                self.create_timer(self.period_s, self.on_realtime_tick, clock=self.wall_clock)
            self.publish_sample()

    def publish_sample(self) -> None:
        t_s = self.t_s
        clock = Clock()
        clock.clock.sec = int(t_s)
        clock.clock.nanosec = int(round((t_s - int(t_s)) * 1e9))
        self.pub_clock.publish(clock)
        n = self.params.n_tanks
        self.pub_levels.publish(array_msg(codec.pack_levels(t_s, self.plant.levels_m),
                                          contract.levels_fields(n)))
        self.pub_applied.publish(array_msg(codec.pack_flows(t_s, self.applied),
                                           contract.flows_fields(n)))
        self.pub_maxima.publish(array_msg(codec.pack_flows(t_s, self.applied_maxima),
                                          contract.maxima_fields(n)))
        self.waiting_since = time.monotonic()
        if self.duration_min and self.k * self.dt_min >= self.duration_min - 1e-9:
            self.finished = True
            self.get_logger().info(f'plant: reached {self.duration_min:g} min, holding')

    # --- inputs ---------------------------------------------------------------------------

    def on_conditions(self, msg: Float64MultiArray) -> None:
        try:
            c = codec.unpack_conditions(msg.data, self.limits)
        except codec.InvalidMessage as exc:
            self.get_logger().error(f'ignored: {exc}')
            return
        self.conditions[codec.stamp_key(c.t_s)] = c
        self.try_advance()

    def on_setpoints(self, msg: Float64MultiArray) -> None:
        try:
            t_s, first, flows = codec.unpack_setpoints(msg.data, self.limits)
        except codec.InvalidMessage as exc:
            self.get_logger().error(f'ignored: {exc}')
            return
        key = codec.stamp_key(t_s)
        if key < codec.stamp_key(self.t_s):
            return  # an answer to a sample already integrated
        slot = self.setpoints.setdefault(key, {})
        for j, q in enumerate(flows, start=first):
            slot[j] = q
        self.try_advance()

    # --- stepping -------------------------------------------------------------------------

    def _conditions_now(self):
        """Real time: the newest conditions stamped at or before the current sample."""
        key = codec.stamp_key(self.t_s)
        stamps = [k for k in self.conditions if k <= key]
        return self.conditions[max(stamps)] if stamps else None

    def _answers(self):
        """Conditions and setpoints of the current sample, or None while incomplete."""
        key = codec.stamp_key(self.t_s)
        conditions = self.conditions.get(key)
        slot = self.setpoints.get(key, {})
        if conditions is None or len(slot) < self.params.n_flows:
            return None
        return conditions, [slot[j] for j in range(self.params.n_flows)]

    def try_advance(self) -> None:
        if not self.started or self.finished:
            return
        if self.mode == 'lockstep' or self.step_due:
            answers = self._answers()
            if answers is not None:
                self.step_due = False
                self.advance(*answers)

    def on_realtime_tick(self) -> None:
        """The wall clock says: integrate the current sample.

        Normally its answers came in long before the tick. If not, the step waits for them
        (try_advance), but at most until the next tick: then it goes on with the newest
        conditions and the last setpoints, so the pace holds whatever a node does.
        """
        if not self.started or self.finished:
            return
        if self.step_due:
            slot = self.setpoints.get(codec.stamp_key(self.t_s), {})
            missing = [j for j in range(self.params.n_flows) if j not in slot]
            self.get_logger().warning(
                f'realtime: answers for t = {self.t_s:g} s late by a sample (missing '
                f'{"conditions, " if self._conditions_now() is None else ""}setpoints of '
                f'{missing}): stepping with the newest values', throttle_duration_sec=10.0)
            self.step_due = False
            self.advance(self._conditions_now(),
                         [slot.get(j, self.last_setpoints[j]) for j in range(self.params.n_flows)])
        self.step_due = True
        self.try_advance()

    def advance(self, conditions, setpoints) -> None:
        if conditions is not None:
            for j, q_max in enumerate(conditions.flow_maxima):
                self.plant.set_flow_maximum(j, q_max)
        self.applied_maxima = list(self.plant.flow_maxima_kg_min)
        result = self.plant.step(setpoints, self.dt_min)
        self.last_setpoints = list(setpoints)
        self.applied = result.applied_flows_kg_min
        for event in result.events:
            text = json.dumps({'t_min': event.t_min, 'tank': event.tank, 'kind': event.kind})
            self.get_logger().warning(f'plant event: {text}')
            self.pub_events.publish(String(data=text))
        done = codec.stamp_key(self.t_s)
        self.setpoints = {k: v for k, v in self.setpoints.items() if k > done}
        self.conditions = {k: v for k, v in self.conditions.items() if k >= done}
        self.k += 1
        self.publish_sample()

    def on_watchdog(self) -> None:
        if not self.started or self.finished or self.waiting_since is None:
            return
        if time.monotonic() - self.waiting_since <= self.timeout_s:
            return
        raise LockstepTimeout(self.describe_missing())

    def describe_missing(self) -> str:
        """Which node did not answer the current sample (for the timeout message)."""
        key = codec.stamp_key(self.t_s)
        conditions = self.conditions.get(key)
        have = self.setpoints.get(key, {})
        missing = [j for j in range(self.params.n_flows) if j not in have]
        who = [] if conditions is not None else ['supervisor_node (conditions)']
        if missing:
            flows = ', '.join(f'q{j}' for j in missing)
            if conditions is not None and conditions.structure == 'mpc':
                who.append(f'mpc_node (flow setpoints {flows})')
            else:
                # Station i owns q_i; station 1 also owns q_0.
                tanks = sorted({max(j, 1) for j in missing})
                who.append(', '.join(f'src_node of tank {i}' for i in tanks)
                           + f' (flow setpoints {flows})')
        return (f'lockstep timeout: no answer within {self.timeout_s:g} s for the sample at '
                f't = {self.t_s:g} s from: ' + '; '.join(who))


def main(args=None):
    return run_node(PlantNode, args, 'plant_node')


if __name__ == '__main__':
    sys.exit(main())
