"""Supervisor node: the active structure, the TPM setpoint, scenarios and manual disturbances.

``ros2 run tank_supervisor supervisor_node --ros-args -p scenario:=q3_plug -p structure:=src_bias``

For every sample the plant publishes, it fires the scenario's events due at that time and
the commands received since the last sample (each validated; a bad one is logged and
ignored), and publishes two messages stamped with the sample: the conditions (what the
controllers are told: measured flow maxima, TPM setpoint, level setpoints, structure code)
and, on a plant-only topic, the disturbances (what the plant does: the true flow maxima,
unmeasured plugs included, and the leaks). ``unmeasured:=true`` makes every plug unmeasured
(the scenario's and the commanded ones). The plant and the controllers use exactly those,
so a scenario plays the same in lockstep as in the in-process simulator.

Switch structure from the command line::

    ros2 topic pub --once /tank_line/cmd/structure std_msgs/msg/String "{data: src_tracking}"

If the MPC reports itself failed (``/tank_line/mpc/status``), or is lost (no heartbeat on
/diagnostics for 0.2 s, or two samples not answered: tank_supervisor.health), the supervisor
switches to ``fallback_structure`` at the next sample (bumpless: the stations start from the
applied flows) and stays there until commanded back. It publishes the line's health
(``/tank_line/health``, latched) on every change: every expected node and its state.
"""
from __future__ import annotations

from dataclasses import replace
import sys

import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import Float64, Float64MultiArray, String

from tank_msgs_py import codec, contract
from tank_msgs_py.contract import Structure
from tank_msgs_py import checkpoint, redundancy
from tank_msgs_py.param_table import LINE_PARAMETERS, Param, STATE_FILE
from tank_msgs_py.ros_diagnostics import Heartbeat, status_msg
from tank_msgs_py.ros_main import run_node
from tank_msgs_py.ros_messages import array_msg
from tank_msgs_py.ros_params import declare_parameters, ParameterError
from tank_msgs_py.ros_qos import topic_qos
from tank_plant.model import LineParams, Q_NOMINAL_KG_MIN
from tank_plant.scenario import (Conditions, Disturbances, Event, load_scenario, Scenario,
                                 ScenarioError, ScenarioPlayer, FLOW_MAX, LEAK, LEVEL_SETPOINT,
                                 STRUCTURE, TPM_SETPOINT)
from tank_supervisor.health import LineHealth, MPC, PLANT, setpoint_owner, station_name

PARAMETERS = LINE_PARAMETERS + (
    Param('structure', Structure.SRC_BIAS, 'Control structure at start',
          choices=contract.STRUCTURES, read_only=True,
          why_fixed=f'it is the structure at start; switch with {contract.CMD_STRUCTURE}'),
    Param('fallback_structure', contract.DEFAULT_FALLBACK, 'Structure to use when the MPC fails '
          '(changeable while running)', choices=contract.SRC_STRUCTURES),
    Param('scenario', '', 'Scenario name or YAML path to play (empty: none)', read_only=True,
          why_fixed='the scenario is loaded and played from the start'),
    Param('unmeasured', False, 'Every plug (scenario and /tank_line/cmd/flow_max) reaches the '
          'plant alone: the conditions keep the maxima the operator knows', read_only=True),
    Param('with_mpc', False, 'An MPC node is part of the line (its health is watched)',
          read_only=True, why_fixed='the nodes whose health is watched are set at start'),
    Param('fallback_on_lost_mpc', True, 'Fall back from a lost MPC: heartbeat stopped or '
          'samples unanswered (real time; in lockstep the plant waits for every answer and for '
          'a respawned MPC, so the run stays deterministic; a reported failure always falls '
          'back; changeable while running)'),
    Param('with_standbys', False, 'Every station (and the MPC) has a hot standby '
          '(<name>_standby): their health is watched, and a lost MPC falls back only when '
          'both members are lost', read_only=True,
          why_fixed='the nodes whose health is watched are set at start'),
    STATE_FILE,
    Param('tpm_setpoint_kg_min', Q_NOMINAL_KG_MIN, 'Throughput setpoint at start [kg/min]',
          (0.0, 9000.0), read_only=True,
          why_fixed=f'it is the setpoint at start; change it with '
                    f'{contract.CMD_TPM_SETPOINT}'),
)


class SupervisorNode(Node):

    def __init__(self):
        super().__init__('supervisor')
        p = declare_parameters(self, PARAMETERS, {
            'fallback_structure': lambda v: setattr(self, 'fallback', v),
            'fallback_on_lost_mpc': lambda v: setattr(self, 'fallback_on_lost', v)})
        self.params = LineParams.from_parameters(p)
        self.limits = codec.LineLimits.of(self.params)
        self.dt_s = p['dt_s']
        self.fallback = p['fallback_structure']
        self.fallback_on_lost = p['fallback_on_lost_mpc']
        self.conditions = replace(Conditions.nominal(self.params, p['structure']),
                                  tpm_setpoint=p['tpm_setpoint_kg_min'])
        self.disturbances = Disturbances.nominal(self.params)
        self.unmeasured = p['unmeasured']
        scenario = Scenario('none', ())
        if p['scenario']:
            try:
                scenario = load_scenario(p['scenario'], self.params)
            except ScenarioError as exc:
                raise ParameterError(f'scenario refused: {exc}') from None
        if self.unmeasured:
            scenario = scenario.unmeasured()
        self.player = ScenarioPlayer(scenario)
        self.pending = []          # validated commands, applied at the next sample
        self.last_key = None
        self.last_t_s = None
        self.state_file = p['state_file']
        saved = checkpoint.load(self.state_file)
        if saved is not None:
            self.restore(saved)
            self.get_logger().warning(
                f'supervisor: continuing from {self.state_file} after t = {self.last_t_s:g} s '
                f'({self.conditions.structure}, {self.player.fired} scenario events fired)')

        self.pub_conditions = self.create_publisher(Float64MultiArray, contract.CONDITIONS,
                                                    topic_qos(contract.CONDITIONS))
        self.pub_disturbances = self.create_publisher(Float64MultiArray, contract.DISTURBANCES,
                                                      topic_qos(contract.DISTURBANCES))
        self.pub_structure = self.create_publisher(String, contract.STRUCTURE,
                                                   topic_qos(contract.STRUCTURE))
        sub = self.create_subscription
        sub(Float64MultiArray, contract.LEVELS, self.on_levels, topic_qos(contract.LEVELS))
        sub(String, contract.CMD_STRUCTURE, self.on_cmd_structure,
            topic_qos(contract.CMD_STRUCTURE))
        sub(Float64MultiArray, contract.CMD_FLOW_MAX, self.on_cmd_flow_max,
            topic_qos(contract.CMD_FLOW_MAX))
        sub(Float64MultiArray, contract.CMD_LEAK, self.on_cmd_leak, topic_qos(contract.CMD_LEAK))
        sub(Float64, contract.CMD_TPM_SETPOINT, self.on_cmd_tpm,
            topic_qos(contract.CMD_TPM_SETPOINT))
        sub(Float64MultiArray, contract.CMD_LEVEL_SETPOINT, self.on_cmd_level_setpoint,
            topic_qos(contract.CMD_LEVEL_SETPOINT))
        sub(String, contract.MPC_STATUS, self.on_mpc_status, topic_qos(contract.MPC_STATUS))
        n = self.params.n_tanks
        controllers = [station_name(i) for i in range(1, n + 1)]
        controllers += [MPC] if p['with_mpc'] else []
        members = [redundancy.member_name(c, role) for c in controllers
                   for role in (redundancy.ROLES if p['with_standbys'] else
                                (redundancy.PRIMARY,))]
        self.mpc_members = [m for m in members if redundancy.primary_of(m) == MPC]
        self.health = LineHealth([PLANT] + members, n, self.dt_s)
        self.health_published = None
        self.pub_health = self.create_publisher(DiagnosticArray, contract.HEALTH,
                                                topic_qos(contract.HEALTH))
        sub(DiagnosticArray, contract.DIAGNOSTICS, self.on_diagnostics,
            topic_qos(contract.DIAGNOSTICS))
        sub(Float64MultiArray, contract.FLOW_SETPOINTS, self.on_setpoints,
            topic_qos(contract.FLOW_SETPOINTS))
        self.create_timer(contract.HEARTBEAT_PERIOD_S, self.check_health,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.heartbeat = Heartbeat(self, lambda: (
            contract.OK, f'structure {self.conditions.structure}', {'last_t_s': self.last_t_s}))
        self.pub_structure.publish(String(data=self.conditions.structure))
        if saved is not None and self.last_t_s is not None:
            # The conditions of the last sample may have been lost with the old process:
            # send them again (the same values; a second copy changes nothing).
            self.publish_conditions(self.last_t_s)
        self.get_logger().info(f"supervisor: structure {p['structure']}, scenario "
                               f"{scenario.name} ({len(scenario.events)} events)")

    # --- commands: validate now, apply at the next sample -----------------------------

    def _queue(self, event: Event, text: str) -> None:
        self.pending.append(event)
        last = 'none yet' if self.last_t_s is None else f't = {self.last_t_s:g} s'
        self.get_logger().info(f'command accepted: {text} (last sample {last}; applies at the '
                               f'next sample)')

    def on_cmd_structure(self, msg: String) -> None:
        try:
            name = codec.parse_structure(msg.data)
        except codec.InvalidMessage as exc:
            self.get_logger().error(f'ignored {contract.CMD_STRUCTURE}: {exc}')
            return
        self._queue(Event(0.0, STRUCTURE, None, name.value), f'structure {name}')

    def on_cmd_flow_max(self, msg: Float64MultiArray) -> None:
        try:
            index, value, measured = codec.parse_cmd_flow_max(msg.data, self.limits)
        except codec.InvalidMessage as exc:
            self.get_logger().error(f'ignored: {exc}')
            return
        measured = measured and not self.unmeasured
        self._queue(Event(0.0, FLOW_MAX, index, value, measured),
                    f'q{index} maximum {value:g} kg/min ({"" if measured else "un"}measured)')

    def on_cmd_leak(self, msg: Float64MultiArray) -> None:
        try:
            tank, value = codec.parse_cmd_leak(msg.data, self.limits)
        except codec.InvalidMessage as exc:
            self.get_logger().error(f'ignored: {exc}')
            return
        self._queue(Event(0.0, LEAK, tank, value), f'tank {tank} leak {value:g} kg/min')

    def on_cmd_tpm(self, msg: Float64) -> None:
        try:
            value = codec.parse_cmd_tpm_setpoint(msg.data, self.limits)
        except codec.InvalidMessage as exc:
            self.get_logger().error(f'ignored: {exc}')
            return
        self._queue(Event(0.0, TPM_SETPOINT, None, value), f'TPM setpoint {value:g} kg/min')

    def on_cmd_level_setpoint(self, msg: Float64MultiArray) -> None:
        try:
            tank, value = codec.parse_cmd_level_setpoint(msg.data, self.limits)
        except codec.InvalidMessage as exc:
            self.get_logger().error(f'ignored: {exc}')
            return
        self._queue(Event(0.0, LEVEL_SETPOINT, tank, value),
                    f'tank {tank} level setpoint {value:g} m')

    def on_mpc_status(self, msg: String) -> None:
        if msg.data.startswith('failed'):
            self.fall_back(f'MPC reports "{msg.data}"')

    def fall_back(self, why: str) -> None:
        """Queue the switch from the MPC to the fallback structure (once)."""
        fallback = Event(0.0, STRUCTURE, None, self.fallback)
        if self.conditions.structure == Structure.MPC and fallback not in self.pending:
            self.get_logger().error(f'{why}: switching to {self.fallback}')
            self.pending.append(fallback)

    # --- health -----------------------------------------------------------------------

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        for status in msg.status:
            level = status.level[0] if isinstance(status.level, bytes) else int(status.level)
            self.health.heard(status.name, now, level, status.message,
                              {kv.key: kv.value for kv in status.values})

    def on_setpoints(self, msg: Float64MultiArray) -> None:
        try:
            t_s, first, flows = codec.unpack_setpoints(msg.data, self.limits)
        except codec.InvalidMessage:
            return  # the plant logs it; here it only counts as no answer
        owner = setpoint_owner(first, len(flows), self.params.n_tanks)
        if owner is not None:
            self.health.answered(owner, t_s)

    def check_mpc(self, now_s: float) -> None:
        """Real time: fall back from a lost MPC (heartbeat gone, or samples unanswered).

        Not in lockstep: the plant steps only once every flow is answered, so a sample this
        node sees unanswered is an answer still in flight to it (DDS orders messages per
        writer, not across writers: a repaired packet can arrive samples late under load).
        With a standby, a lost heartbeat counts only when both members are lost.
        """
        if not self.fallback_on_lost or not self.mpc_members:
            return
        state = self.health.state(MPC, now_s)
        if state.level == contract.ERROR or len(
                self.health.lost(now_s, self.mpc_members)) == len(self.mpc_members):
            self.fall_back(f'MPC lost ({state.message})')

    def check_health(self) -> None:
        """Publish the health on change; fall back from an MPC whose heartbeat stopped."""
        now = time.monotonic()
        self.check_mpc(now)
        states = self.health.states(now)
        summary = {name: (s.level, s.message if s.level else '', s.driving)
                   for name, s in states.items()}
        if summary == self.health_published:
            return
        self.health_published = summary
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status_msg(name, s.level, s.message,
                                 {'last_answer_t_s': s.last_answer_t_s} if s.role is None else
                                 {'last_answer_t_s': s.last_answer_t_s, 'role': s.role,
                                  'driving': s.driving})
                      for name, s in states.items()]
        self.pub_health.publish(msg)
        lost = [f'{n} {contract.LEVEL_NAMES[lv]} ({m})' for n, (lv, m, _d) in summary.items()
                if lv]
        if lost:
            self.get_logger().warning('health: ' + '; '.join(lost))

    # --- per sample -------------------------------------------------------------------

    def on_levels(self, msg: Float64MultiArray) -> None:
        try:
            t_s, _levels = codec.unpack_levels(msg.data, self.limits)
        except codec.InvalidMessage as exc:
            self.get_logger().error(f'ignored: {exc}')
            return
        key = codec.stamp_key(t_s)
        if self.last_key is not None and key <= self.last_key:
            return
        self.last_key = key
        self.last_t_s = t_s
        # The scenario's clock is the sample index, as in the in-process simulator.
        t_min = round(t_s / self.dt_s) * (self.dt_s / 60.0)
        before = self.conditions.structure
        self.health.new_sample(t_s, before)
        self.check_mpc(time.monotonic())
        self.conditions, fired = self.player.advance(self.conditions, t_min)
        self.disturbances = self.disturbances.apply_all(fired + self.pending)
        for event in fired:
            self.get_logger().info(f'scenario event at {t_min:g} min: {event.kind} '
                                   f'{event.target if event.target is not None else ""} '
                                   f'{event.value}')
        for event in self.pending:
            self.conditions = self.conditions.apply(event)
        if self.pending:
            self.get_logger().info(f'applied {len(self.pending)} command(s) at t = {t_s:g} s')
        self.pending = []
        c = self.conditions
        self.publish_conditions(t_s)
        if c.structure != before:
            self.get_logger().info(f'structure {before} -> {c.structure} at {t_min:g} min')
            self.pub_structure.publish(String(data=c.structure))
        if self.state_file:
            checkpoint.save(self.state_file, self.state())

    def publish_conditions(self, t_s: float) -> None:
        """The sample's conditions (controllers) and disturbances (the plant alone)."""
        c, d, n = self.conditions, self.disturbances, self.params.n_tanks
        self.pub_disturbances.publish(array_msg(
            codec.pack_disturbances(t_s, d.flow_maxima, d.leaks_kg_min),
            contract.disturbances_fields(n)))
        self.pub_conditions.publish(array_msg(
            codec.pack_conditions(t_s, c.structure, c.tpm_setpoint, c.flow_maxima,
                                  c.level_setpoints),
            contract.conditions_fields(n)))

    # --- checkpoint -------------------------------------------------------------------

    def state(self) -> dict:
        """The conditions in force, the scenario's progress and the queued commands."""
        c = self.conditions
        return {'last_key': self.last_key, 'last_t_s': self.last_t_s,
                'conditions': {'flow_maxima': list(c.flow_maxima),
                               'tpm_setpoint': c.tpm_setpoint,
                               'level_setpoints': list(c.level_setpoints),
                               'structure': str(c.structure)},
                'disturbances': {'flow_maxima': list(self.disturbances.flow_maxima),
                                 'leaks_kg_min': list(self.disturbances.leaks_kg_min)},
                'fired': self.player.fired,
                'pending': [[e.t_min, e.kind, e.target, e.value, e.measured]
                            for e in self.pending]}

    def restore(self, state: dict) -> None:
        """Continue from :meth:`state`: a plug stays, fired events do not fire again."""
        c = state['conditions']
        self.conditions = Conditions(tuple(c['flow_maxima']), float(c['tpm_setpoint']),
                                     tuple(c['level_setpoints']),
                                     Structure.parse(c['structure']))
        d = state.get('disturbances')
        self.disturbances = (Disturbances(tuple(d['flow_maxima']), tuple(d['leaks_kg_min']))
                             if d is not None else Disturbances(self.conditions.flow_maxima,
                                                                (0.0,) * self.params.n_tanks))
        self.player.skip(int(state['fired']))
        self.pending = [Event(*e) for e in state['pending']]
        self.last_key, self.last_t_s = state['last_key'], state['last_t_s']


def main(args=None):
    return run_node(SupervisorNode, args, 'supervisor_node')


if __name__ == '__main__':
    sys.exit(main())
