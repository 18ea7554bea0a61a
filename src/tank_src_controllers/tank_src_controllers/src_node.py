"""SRC node: the level control station of one tank (tank_src_controllers.structures).

``ros2 run tank_src_controllers src_node --ros-args -p tank:=2 -p structure:=src_bias``

Tank i owns its outlet valve q_i (tank 1 also q_0, the TPM). For sample k it needs the
levels and the applied flows (plant), the conditions (supervisor), the inlet demand of
station i+1 for the same sample and the outlet offer of station i-1 from the previous
sample; it then publishes its demand (read by both neighbours) and the setpoints of the
flows it owns. Stations therefore answer downstream first, as ``SrcLine`` computes them in
the in-process simulator, and a lockstep run reproduces it exactly.

The law is the one the supervisor's conditions name; ``structure`` is the law to start
from. While the MPC is active the station only listens; when an SRC structure is active
again it starts from the applied flows (bumpless).
"""
from __future__ import annotations

import re
import sys

from rclpy.node import Node
from rcl_interfaces.msg import ParameterType
from std_msgs.msg import Float64MultiArray

from tank_msgs_py import codec, contract
from tank_msgs_py.ros import (array_msg, declare_parameters, Param, ParameterError, run_node,
                              SampleInputs, topic_qos)
from tank_plant.model import LineParams
from tank_src_controllers.structures import (SRC_STRUCTURES, station_inputs, TAU_C_MIN,
                                             TankStation)

DOWNSTREAM, UPSTREAM = 'downstream', 'upstream'

PARAMETERS = (
    Param('tank', 1, 'Which tank this station controls (1..n_tanks)', (1, 50)),
    Param('n_tanks', 3, 'Number of tanks N (must match the plant)', (1, 50)),
    Param('structure', 'src_bias', 'Law to start with (the supervisor\'s conditions rule)',
          choices=SRC_STRUCTURES),
    Param('areas_m2', [], 'Tank areas [m^2] used for the SIMC tuning (empty: pi*4^2)',
          (1e-3, 1e6), array_type=ParameterType.PARAMETER_DOUBLE_ARRAY),
    Param('heights_m', [], 'Tank heights [m] for validation (empty: default)', (1e-3, 1e3),
          array_type=ParameterType.PARAMETER_DOUBLE_ARRAY),
    Param('tau_c_min', TAU_C_MIN, 'SIMC closed-loop time constant [min]', (0.01, 1000.0)),
    Param('dt_s', 10.0, 'Sample time [s] (must match the plant)', (0.01, 3600.0)),
)


class SrcNode(Node):

    def __init__(self, node_name: str = 'src_station'):
        super().__init__(node_name)
        p = declare_parameters(self, PARAMETERS)
        n, i = p['n_tanks'], p['tank']
        if not 1 <= i <= n:
            raise ParameterError(f'parameter refused: tank {i} outside 1..{n}')
        self.tank, self.n = i, n
        self.params = LineParams(n_tanks=n, areas_m2=tuple(p['areas_m2']) or None,
                                 heights_m=tuple(p['heights_m']) or None)
        self.limits = codec.LineLimits(n, self.params.q_max_kg_min, self.params.heights_m)
        self.station = TankStation(i, self.params, p['structure'], tau_c_min=p['tau_c_min'])
        self.dt_min = p['dt_s'] / 60.0
        self.inputs = SampleInputs(self, self.limits, self.try_compute,
                                   extra_parts=[DOWNSTREAM] if i < n else [])
        self.was_active = False     # SRC active at the previous sample

        self.pub_demand = self.create_publisher(Float64MultiArray, contract.tank_topic(i),
                                                topic_qos(contract.tank_topic(i)))
        self.pub_setpoints = self.create_publisher(Float64MultiArray, contract.FLOW_SETPOINTS,
                                                   topic_qos(contract.FLOW_SETPOINTS))
        for neighbour, part in ((i + 1, DOWNSTREAM), (i - 1, UPSTREAM)):
            if 1 <= neighbour <= n:
                self.inputs.subscribe(
                    contract.tank_topic(neighbour),
                    lambda data, tank=neighbour: codec.unpack_demand(data, self.limits, tank),
                    lambda d, part=part: self.inputs.parts.add(part, d.t_s, d))
        self.get_logger().info(f'station of tank {i}/{n}: {p["structure"]}, Kc '
                               f'{self.station.kc:.5g} (kg/min)/m, tau_I '
                               f'{self.station.tau_i_min:g} min')

    # --- one sample --------------------------------------------------------------------

    def try_compute(self) -> None:
        t_s = self.inputs.ready()
        if t_s is None:
            return
        conditions = self.inputs.get(SampleInputs.CONDITIONS, t_s)
        applied = self.inputs.get(SampleInputs.APPLIED, t_s)
        active = conditions.structure in SRC_STRUCTURES
        previous_t = t_s - self.dt_min * 60.0
        if active and self.was_active and self.tank > 1:
            # The upstream offer of the previous sample; wait for it.
            upstream = self.inputs.get(UPSTREAM, previous_t)
            if upstream is None:
                return
            offer = upstream.outlet_offer
        else:
            # First active sample (start, or back from the MPC): the applied inlet flow.
            offer = applied[self.tank - 1] if self.tank > 1 else None
        self.inputs.answered(t_s)
        if not active:
            self.was_active = False
            return
        if not self.was_active:
            self.station.reseed()
        self.station.switch(conditions.structure)
        downstream = self.inputs.get(DOWNSTREAM, t_s)
        inputs = station_inputs(
            self.tank, self.inputs.get(SampleInputs.LEVELS, t_s), conditions.level_setpoints,
            conditions.flow_maxima, conditions.tpm_setpoint, applied,
            downstream.inlet_demand if downstream is not None else float('inf'),
            offer if offer is not None else float('inf'))
        out = self.station.step(inputs, self.dt_min)
        self.was_active = True
        self.pub_demand.publish(array_msg(
            codec.pack_demand(t_s, out.outlet_demand, out.inlet_demand, out.outlet_offer,
                              out.v, out.p_term, out.i_term), contract.DEMAND_FIELDS))
        if self.tank == 1:
            values = codec.pack_setpoints(t_s, 0, [out.inlet_setpoint, out.outlet_setpoint])
        else:
            values = codec.pack_setpoints(t_s, self.tank, [out.outlet_setpoint])
        self.pub_setpoints.publish(array_msg(values))
        self.inputs.parts.drop_before(previous_t)


def node_name_for(argv) -> str:
    """'src_tank_<i>' from a ``-p tank:=<i>`` override, so stations have distinct names."""
    match = re.search(r'(?:^|\s)tank:=(\d+)(?:\s|$)', ' '.join(argv or []))
    return f'src_tank_{match.group(1)}' if match else 'src_station'


def main(args=None):
    name = node_name_for(sys.argv if args is None else args)
    return run_node(lambda: SrcNode(name), args, 'src_node')


if __name__ == '__main__':
    sys.exit(main())
