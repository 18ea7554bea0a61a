"""Supervisor node: the active structure, the TPM setpoint, scenarios and manual disturbances.

``ros2 run tank_supervisor supervisor_node --ros-args -p scenario:=q3_plug -p structure:=src_bias``

For every sample the plant publishes, it fires the scenario's events due at that time and
the commands received since the last sample (each validated; a bad one is logged and
ignored), and publishes two messages stamped with the sample: the conditions (what the
controllers are told: measured flow maxima, TPM setpoint, level setpoints, structure code)
and, on a plant-only topic, the disturbances (what the plant does: the true flow maxima,
unmeasured plugs included, the leaks and the level transmitters' faults, e.g.
``ros2 topic pub --once /tank_line/cmd/sensor std_msgs/msg/String "{data: '2 stuck 0'}"``).
``unmeasured:=true`` makes every plug unmeasured (the scenario's and the commanded ones).
The plant and the controllers use exactly those, so a scenario plays the same in lockstep as
in the in-process simulator.

Switch structure from the command line::

    ros2 topic pub --once /tank_line/cmd/structure std_msgs/msg/String "{data: src_tracking}"

If the MPC reports itself failed (``/tank_line/mpc/status``), or is lost (no heartbeat on
/diagnostics for 0.2 s, or two samples not answered: tank_supervisor.health), the supervisor
switches to ``fallback_structure`` at the next sample (bumpless: the stations start from the
applied flows) and stays there until commanded back. It publishes the line's health
(``/tank_line/health``, latched) on every change: every expected node and its state.
"""
from __future__ import annotations

import sys

import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import Float64, Float64MultiArray, String

from tank_msgs_py import codec, command_codec, contract
from tank_msgs_py.contract import (MPC_NODE, PLANT_NODE, setpoint_owner, station_name,
                                   Structure, SUPERVISOR_NODE)
from tank_msgs_py import checkpoint, redundancy
from tank_msgs_py.param_table import LINE_PARAMETERS, Param, STATE_FILE
from tank_msgs_py.ros_diagnostics import Heartbeat, status_level, status_msg
from tank_msgs_py.ros_main import run_node
from tank_msgs_py.ros_messages import array_msg
from tank_msgs_py.ros_params import declare_parameters, ParameterError
from tank_msgs_py.ros_qos import topic_qos
from tank_plant.model import LineParams, Q_MAX_KG_MIN, Q_NOMINAL_KG_MIN
from tank_plant.commands import describe, SUPERVISOR_COMMANDS
from tank_plant.scenario import load_scenario, Scenario, ScenarioError
from tank_supervisor.health import LineHealth
from tank_supervisor.supervision import Supervision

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
          (0.0, Q_MAX_KG_MIN), read_only=True,
          why_fixed=f'it is the setpoint at start; change it with '
                    f'{contract.CMD_TPM_SETPOINT}'),
)


class SupervisorNode(Node):

    def __init__(self, node_name: str = SUPERVISOR_NODE, **node_options):
        super().__init__(node_name, **node_options)
        p = declare_parameters(self, PARAMETERS, {
            'fallback_structure': lambda v: setattr(self.supervision, 'fallback',
                                                    Structure.parse(v, src_only=True)),
            'fallback_on_lost_mpc': lambda v: setattr(self, 'fallback_on_lost', v)})
        self.params = LineParams.from_parameters(p)
        self.limits = codec.LineLimits.of(self.params)
        self.dt_s = p['dt_s']
        self.fallback_on_lost = p['fallback_on_lost_mpc']
        scenario = Scenario('none', ())
        if p['scenario']:
            try:
                scenario = load_scenario(p['scenario'], self.params)
            except ScenarioError as exc:
                raise ParameterError(f'scenario refused: {exc}') from None
        #: The per-sample rule: conditions, disturbances, commands, fallback (pure).
        self.supervision = Supervision(self.params, scenario, p['structure'],
                                       p['fallback_structure'], p['tpm_setpoint_kg_min'],
                                       p['unmeasured'])
        self.last_key = None
        self.last_t_s = None
        self.state_file = p['state_file']
        saved = checkpoint.load(self.state_file)
        if saved is not None:
            self.restore(saved)
            self.get_logger().warning(
                f'supervisor: continuing from {self.state_file} after t = {self.last_t_s:g} s '
                f'({self.conditions.structure}, {self.supervision.player.fired} scenario '
                f'events fired)')

        self.pub_conditions = self.create_publisher(Float64MultiArray, contract.CONDITIONS,
                                                    topic_qos(contract.CONDITIONS))
        self.pub_disturbances = self.create_publisher(Float64MultiArray, contract.DISTURBANCES,
                                                      topic_qos(contract.DISTURBANCES))
        self.pub_structure = self.create_publisher(String, contract.STRUCTURE,
                                                   topic_qos(contract.STRUCTURE))
        self.pub_command_log = self.create_publisher(String, contract.COMMAND_LOG,
                                                     topic_qos(contract.COMMAND_LOG))
        self.pub_fallback = self.create_publisher(String, contract.FALLBACK,
                                                  topic_qos(contract.FALLBACK))
        sub = self.create_subscription
        sub(Float64MultiArray, contract.LEVELS, self.on_levels, topic_qos(contract.LEVELS))
        message_types = {contract.STRING: String, contract.FLOAT64: Float64,
                         contract.FLOAT64_MULTI_ARRAY: Float64MultiArray}
        for topic in SUPERVISOR_COMMANDS:
            sub(message_types[contract.find_topic(topic).type], topic,
                lambda msg, topic=topic: self.on_command(topic, msg.data), topic_qos(topic))
        sub(String, contract.MPC_STATUS, self.on_mpc_status, topic_qos(contract.MPC_STATUS))
        n = self.params.n_tanks
        controllers = [station_name(i) for i in range(1, n + 1)]
        controllers += [MPC_NODE] if p['with_mpc'] else []
        members = [redundancy.member_name(c, role) for c in controllers
                   for role in (redundancy.ROLES if p['with_standbys'] else
                                (redundancy.PRIMARY,))]
        self.mpc_members = [m for m in members if redundancy.primary_of(m) == MPC_NODE]
        self.health = LineHealth([PLANT_NODE] + members, n, self.dt_s)
        self.health_published = None
        self.pub_health = self.create_publisher(DiagnosticArray, contract.HEALTH,
                                                topic_qos(contract.HEALTH))
        sub(DiagnosticArray, contract.DIAGNOSTICS, self.on_diagnostics,
            topic_qos(contract.DIAGNOSTICS))
        sub(Float64MultiArray, contract.FLOW_SETPOINTS, self.on_setpoints,
            topic_qos(contract.FLOW_SETPOINTS))
        self.create_timer(contract.HEARTBEAT_FASTEST_S, self.check_health,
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

    def on_command(self, topic: str, data) -> None:
        """A command (tank_plant.commands): checked now, applied at the next sample."""
        try:
            event = self.supervision.command(topic, data, self.limits)
        except codec.InvalidMessage as exc:
            self.get_logger().error(f'ignored {topic}: {exc}')
            self.log_command(topic, False, str(exc))
            return
        last = 'none yet' if self.last_t_s is None else f't = {self.last_t_s:g} s'
        self.get_logger().info(f'command accepted: {describe(event)} (last sample {last}; '
                               f'applies at the next sample)')
        self.log_command(topic, True, describe(event))

    def log_command(self, topic: str, accepted: bool, text: str) -> None:
        """The verdict on a command, on the command log (contract.COMMAND_LOG)."""
        self.pub_command_log.publish(String(data=command_codec.pack_command_log(
            topic, accepted, text, self.last_t_s)))

    def on_mpc_status(self, msg: String) -> None:
        if msg.data.startswith('failed'):
            self.fall_back(f'MPC reports "{msg.data}"')

    def fall_back(self, why: str) -> None:
        """Queue the switch from the MPC to the fallback structure (once)."""
        if self.supervision.fall_back():
            self.get_logger().error(command_codec.fallback_text(why, self.supervision.fallback))
            applies = 0.0 if self.last_t_s is None else self.last_t_s + self.dt_s
            self.pub_fallback.publish(String(data=command_codec.pack_fallback(
                applies, self.supervision.fallback, why)))

    # --- health -----------------------------------------------------------------------

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        for status in msg.status:
            self.health.heard(status.name, now, status_level(status), status.message,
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
        A lost heartbeat counts only when every member's is lost (both, with a standby)
        and the current sample is not answered (LineHealth.controller_lost).
        """
        if not self.fallback_on_lost or not self.mpc_members:
            return
        why = self.health.controller_lost(now_s, MPC_NODE, self.mpc_members)
        if why is not None:
            self.fall_back(f'MPC lost ({why})')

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
        k = round(t_s / self.dt_s)
        self.health.new_sample(t_s, self.conditions.structure)
        self.check_mpc(time.monotonic())
        changes = self.supervision.sample(k, self.dt_s / 60.0)
        t_min = k * self.dt_s / 60.0
        for event in changes.fired:
            self.get_logger().info(f'scenario event at {t_min:g} min: {event.kind} '
                                   f'{event.target if event.target is not None else ""} '
                                   f'{event.value}')
        if changes.commands:
            self.get_logger().info(f'applied {len(changes.commands)} command(s) at '
                                   f't = {t_s:g} s')
        c = self.conditions
        self.publish_conditions(t_s)
        if c.structure != changes.structure_before:
            self.get_logger().info(f'structure {changes.structure_before} -> {c.structure} '
                                   f'at {t_min:g} min')
            self.pub_structure.publish(String(data=c.structure))
        if self.state_file:
            checkpoint.save(self.state_file, self.state())

    @property
    def conditions(self):
        """The conditions in force (what the controllers are told)."""
        return self.supervision.conditions

    def publish_conditions(self, t_s: float) -> None:
        """The sample's conditions (controllers) and disturbances (the plant alone)."""
        c, d, n = self.conditions, self.supervision.disturbances, self.params.n_tanks
        self.pub_disturbances.publish(array_msg(
            codec.pack_disturbances(t_s, d.flow_maxima, d.leaks_kg_min,
                                    [(f.mode, f.value_m) for f in d.sensor_faults]),
            contract.disturbances_fields(n)))
        self.pub_conditions.publish(array_msg(
            codec.pack_conditions(t_s, c.structure, c.tpm_setpoint, c.flow_maxima,
                                  c.level_setpoints),
            contract.conditions_fields(n)))

    # --- checkpoint -------------------------------------------------------------------

    def state(self) -> dict:
        """The supervision's state (conditions, scenario, queue) and the last sample."""
        return dict(self.supervision.state(), last_key=self.last_key, last_t_s=self.last_t_s)

    def restore(self, state: dict) -> None:
        """Continue from :meth:`state`: a plug stays, fired events do not fire again."""
        self.supervision.restore(state)
        self.last_key, self.last_t_s = state['last_key'], state['last_t_s']


def main(args=None):
    return run_node(SupervisorNode, args, 'supervisor_node')


if __name__ == '__main__':
    sys.exit(main())
