"""SRC node: the level control station of one tank (tank_src_controllers.structures).

``ros2 run tank_src_controllers src_node --ros-args -p tank:=2 -p structure:=src_bias``

Tank i owns its outlet valve q_i (tank 1 also q_0, the TPM). For sample k it needs the
levels and the applied flows (plant), the conditions (supervisor), the inlet demand of
station i+1 for the same sample and the outlet offer of station i-1 from the previous
sample; it then publishes its demand (read by both neighbours) and the setpoints of the
flows it owns. Stations therefore answer downstream first, as ``SrcLine`` computes them in
the in-process simulator, and a lockstep run reproduces it exactly.

Hot standby: ``-p role:=standby`` starts the station's standby (node
``src_tank_<i>_standby``): it subscribes to everything the primary does and runs the same
protocol every sample, so its state tracks the primary's, but publishes nothing while it
stands by. Which member drives is the pure :class:`tank_msgs_py.redundancy.Arbiter`: the
standby takes over when the primary's answer to a sample is missing ``takeover_s`` after the
sample's inputs; a returning primary comes back as standby until a drive command
(``/tank_line/cmd/drive``) names it.

The law is the one the supervisor's conditions name; ``structure`` is the law to start
from. While the MPC is active the station only listens; when an SRC structure is active
again it starts from the applied flows (bumpless). What to compute when is the pure
:class:`tank_src_controllers.protocol.StationProtocol`, the same object the in-process
``SrcLine`` uses: this node only feeds it messages and publishes its replies.
"""
from __future__ import annotations

import re
import sys
import time

from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from tank_msgs_py import codec, contract
from tank_msgs_py import checkpoint, redundancy
from tank_msgs_py.param_table import (LINE_PARAMETERS, MAX_TANKS, Param, REDUNDANCY_PARAMETERS,
                                      STATE_FILE)
from tank_msgs_py.ros_diagnostics import Heartbeat
from tank_msgs_py.pace import FROM_PACE
from tank_msgs_py.ros_main import run_node
from tank_msgs_py.ros_messages import array_msg, subscribe_validated
from tank_msgs_py.ros_params import declare_parameters, ParameterError
from tank_msgs_py.ros_qos import topic_qos
from tank_msgs_py.ros_pace import PacedDeadline
from tank_msgs_py.ros_redundancy import PairShell
from tank_msgs_py.sync import Idle
from tank_plant.model import LineParams
from tank_src_controllers.protocol import StationProtocol, StationReply
from tank_plant.level_observer import DISTURBANCE_NOISE_KG_MIN, fault_report, NOISE_M
from tank_src_controllers.structures import PV_AUTO, PV_SOURCES, TAU_C_MIN, TankStation

PARAMETERS = LINE_PARAMETERS + (
    Param('tank', 1, 'Which tank this station controls (1..n_tanks)', (1, MAX_TANKS),
          read_only=True, why_fixed='a station is the station of one tank'),
    Param('structure', contract.Structure.SRC_BIAS,
          'Law to start with (the supervisor\'s conditions rule)',
          choices=contract.SRC_STRUCTURES, read_only=True,
          why_fixed='the supervisor\'s conditions choose the law; switch with '
                    + contract.CMD_STRUCTURE),
    Param('tau_c_min', TAU_C_MIN, 'SIMC closed-loop time constant [min] (changeable while '
          'running: retunes K_c and tau_I bumplessly at the next sample)', (0.01, 1000.0)),
    Param('pv_source', PV_AUTO, 'Level the law controls while the reading is good: auto (the '
          'estimate for src_tracking, the reading for the report\'s structures), estimate or '
          'reading; a rejected reading is never used (changeable while running)',
          choices=PV_SOURCES),
    Param('pv_noise_m', NOISE_M, 'Level estimate: standard deviation of the reading\'s noise '
          '[m] (Kalman tuning, docs/structures.md; changeable while running)', (1e-6, 1.0)),
    Param('pv_disturbance_kg_min', DISTURBANCE_NOISE_KG_MIN, 'Level estimate: how fast an '
          'unmeasured outflow may change, standard deviation per sample [kg/min] (Kalman '
          'tuning; changeable while running)', (0.0, 1000.0)),
    Param('neighbour_timeout_s', FROM_PACE, 'Real time: wall seconds to wait for a '
          'neighbour\'s demand before its substitute (0: wait, as lockstep must; -1: half a '
          'sample from the line\'s pace, 0 in lockstep)', (FROM_PACE, 3600.0),
          read_only=True, why_fixed='a given deadline is fixed; -1 follows the pace'),
    STATE_FILE,
) + REDUNDANCY_PARAMETERS


class SrcNode(Node):

    def __init__(self, node_name: str = 'src_station', **node_options):
        super().__init__(node_name, **node_options)
        p = declare_parameters(self, PARAMETERS, {
            'tau_c_min': self.retune,
            'pv_source': lambda v: self.protocol.station.set_pv_source(v),
            'pv_noise_m': lambda v: self.retune_estimate(noise_m=v),
            'pv_disturbance_kg_min': lambda v: self.retune_estimate(disturbance_kg_min=v)})
        self.params = LineParams.from_parameters(p)
        n, i = self.params.n_tanks, p['tank']
        if not 1 <= i <= n:
            raise ParameterError(f'parameter refused: tank {i} outside 1..{n}')
        self.tank = i
        self.limits = codec.LineLimits.of(self.params)
        # The station tunes with the line as it models it (model_areas_m2: model error).
        station = TankStation(i, self.params.model_line(), p['structure'],
                              tau_c_min=p['tau_c_min'], pv_source=p['pv_source'],
                              pv_noise_m=p['pv_noise_m'],
                              pv_disturbance_kg_min=p['pv_disturbance_kg_min'],
                              dt_min=p['dt_s'] / 60.0)
        self.protocol = StationProtocol(station, n, p['dt_s'])
        self.state_file = p['state_file']
        saved = checkpoint.load(self.state_file)
        resent = self.protocol.restore(saved) if saved is not None else None
        self.pair = PairShell(self, p, self.limits, saved)
        self.arbiter = self.pair.arbiter
        self.last_reply = None
        # Nothing arrives from a dead neighbour: the deadline is looked at on the wall clock.
        self.deadline = PacedDeadline(self, 'neighbour_timeout_s', p['neighbour_timeout_s'],
                                      self.protocol.set_timeout, self.answer)
        self.heartbeat = Heartbeat(self, self.state)

        self.pub_demand = self.create_publisher(Float64MultiArray, contract.tank_topic(i),
                                                topic_qos(contract.tank_topic(i)))
        self.pub_setpoints = self.create_publisher(Float64MultiArray, contract.FLOW_SETPOINTS,
                                                   topic_qos(contract.FLOW_SETPOINTS))
        limits, sub = self.limits, self._subscribe
        sub(contract.LEVELS, lambda d: codec.unpack_levels(d, limits),
            lambda v: self.protocol.add_levels(*v))
        sub(contract.APPLIED_FLOWS, lambda d: codec.unpack_flows(d, limits),
            lambda v: self.protocol.add_applied(*v))
        sub(contract.CONDITIONS, lambda d: codec.unpack_conditions(d, limits),
            lambda stamped: self.protocol.add_conditions(*stamped))
        for neighbour in (i - 1, i + 1):
            if 1 <= neighbour <= n:
                sub(contract.tank_topic(neighbour),
                    lambda d, tank=neighbour: codec.unpack_demand(d, limits, tank),
                    lambda d, tank=neighbour: self.protocol.add_demand(tank, d))
        # Our own demand topic: the partner's answers (rules 2 and 4 of the arbiter).
        self.create_subscription(Float64MultiArray, contract.tank_topic(i), self.on_own_demand,
                                 topic_qos(contract.tank_topic(i)))
        if saved is not None:
            self.get_logger().warning(f'station {i}: continuing from {self.state_file}')
        if resent is not None and self.arbiter.driving:
            self.publish(resent)
        self.get_logger().info(f'station of tank {i}/{n} ({p["role"]}, '
                               f'{"drives" if self.arbiter.driving else "stands by"}): '
                               f'{p["structure"]}, Kc {station.kc:.5g} (kg/min)/m, '
                               f'tau_I {station.tau_i_min:g} min')

    def retune(self, tau_c_min: float) -> None:
        """Parameter ``tau_c_min`` changed: SIMC retune, bumpless at the next sample."""
        station = self.protocol.station
        station.retune(tau_c_min)
        self.get_logger().info(f'station {self.tank}: tau_c {tau_c_min:g} min, Kc '
                               f'{station.kc:.5g} (kg/min)/m, tau_I {station.tau_i_min:g} min '
                               'from the next sample')

    def retune_estimate(self, noise_m=None, disturbance_kg_min=None) -> None:
        """A level-estimate parameter changed: the new gain from the next sample."""
        observer = self.protocol.station.observer
        observer.retune(observer.noise_m if noise_m is None else noise_m,
                        observer.disturbance_noise_kg_min if disturbance_kg_min is None
                        else disturbance_kg_min)
        self.get_logger().info(f'station {self.tank}: level estimate with noise '
                               f'{observer.noise_m:g} m, disturbance '
                               f'{observer.disturbance_noise_kg_min:g} kg/min per sample')

    def _subscribe(self, topic, unpack, store):
        subscribe_validated(self, Float64MultiArray, topic, unpack, store,
                            self.pair.after_message(self.answer), on_message=self.pair.on_message)

    def on_own_demand(self, msg: Float64MultiArray) -> None:
        try:
            demand = codec.unpack_demand(msg.data, self.limits, self.tank)
        except codec.InvalidMessage:
            return  # the neighbours log it
        self.pair.partner_message(msg, demand.t_s)

    def state(self):
        """Heartbeat: WARN while the tank's reading is rejected (naming the tank and the
        mode) or a neighbour's message is replaced by its substitute. Its values include
        the tuning in force (SIMC tau_c, and the Kc and tau_I it gives)."""
        reply = self.last_reply
        station = self.protocol.station
        seen = station.observation
        values = dict(self.pair.values(),
                      last_answer_t_s=None if reply is None else reply.t_s,
                      tau_c_min=station.tau_c_min, kc_kg_min_per_m=station.kc,
                      tau_i_min=station.tau_i_min)
        if seen is not None:
            values.update(reading_mode=seen.mode, level_estimate_m=seen.level_m)
            faults = fault_report([seen.mode], [self.tank])
            if faults:
                return contract.WARN, faults, values
        if reply is not None and reply.substituted:
            return contract.WARN, f'substitute for {", ".join(reply.substituted)}', values
        return contract.OK, 'ok', values

    def answer(self) -> None:
        """Publish the protocol's reply to the newest sample, if it has one now."""
        reply = self.protocol.poll(time.monotonic())
        if isinstance(reply, Idle):
            self.arbiter.idle(reply.t_s)
        if not isinstance(reply, StationReply):
            return
        if reply.substituted and (self.last_reply is None or not self.last_reply.substituted):
            self.get_logger().warning(f'no {" and no ".join(reply.substituted)} message by the '
                                      f'deadline at t = {reply.t_s:g} s: using substitutes')
        self.last_reply = reply

        # The standby computed the same sample; only the member that drives publishes.
        self.pair.answer(reply.t_s, self.state_file, lambda: self.protocol.state(reply),
                         lambda: self.publish(reply))

    def publish(self, reply: StationReply) -> None:
        d = reply.demand
        name = self.get_name()
        self.pub_demand.publish(array_msg(
            codec.pack_demand(d.t_s, d.outlet_demand, d.inlet_demand, d.outlet_offer, d.v,
                              d.p_term, d.i_term), contract.DEMAND_FIELDS, publisher=name))
        self.pub_setpoints.publish(array_msg(
            codec.pack_setpoints(reply.t_s, reply.first_flow_index, reply.setpoints),
            publisher=name))


def node_name_for(argv) -> str:
    """'src_tank_<i>' from a ``-p tank:=<i>`` override (``src_tank_<i>_standby`` with
    ``-p role:=standby``), so stations have distinct names."""
    text = ' '.join(argv or [])
    match = re.search(r'(?:^|\s)tank:=(\d+)(?:\s|$)', text)
    if not match:
        return 'src_station'
    return redundancy.member_name(contract.station_name(int(match.group(1))),
                                  redundancy.role_in_args(argv))


def main(args=None):
    name = node_name_for(sys.argv if args is None else args)
    return run_node(lambda: SrcNode(name), args, 'src_node')


if __name__ == '__main__':
    sys.exit(main())
