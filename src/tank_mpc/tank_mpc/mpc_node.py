"""MPC node: one model predictive controller for the whole line (tank_mpc.controller).

``ros2 run tank_mpc mpc_node --ros-args -p formulation:=qp``

For each sample in which the supervisor's conditions name ``mpc``, it takes the levels, the
applied flows and the conditions (flow maxima, TPM and level setpoints), estimates what it
does not measure (``offset_free``, default true: tank_mpc.offset_free), solves, and
publishes the setpoints of all flows q_0..q_N, the solver's diagnostics and the estimate.
The failure policy is the pure one of ``LineMpc``: a failed or late solve applies the next
move of the last good plan; after ``failures_until_failed`` in a row the node publishes
``failed: <reason>`` on the status topic and the supervisor switches to its fallback SRC
structure (bumpless). While another structure is active the node only listens.
"""
from __future__ import annotations

import os
import sys
import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String

from tank_msgs_py import codec, contract
from tank_msgs_py import checkpoint
from tank_msgs_py.param_table import LINE_PARAMETERS, Param, STATE_FILE
from tank_msgs_py.ros_diagnostics import Heartbeat
from tank_msgs_py.ros_main import run_node
from tank_msgs_py.ros_messages import array_msg, subscribe_validated
from tank_msgs_py.ros_params import declare_parameters
from tank_msgs_py.ros_qos import topic_qos
from tank_plant.model import LineParams

from tank_mpc.controller import LineMpc
from tank_mpc.protocol import MpcProtocol, MpcReply
from tank_mpc.settings import MpcSettings

DEFAULTS = MpcSettings()

_BUILT = 'the solver is built with it when the node starts'
_RETUNE = ' (changeable while running: from the next solve)'

PARAMETERS = LINE_PARAMETERS + (
    Param('formulation', DEFAULTS.formulation, 'qp (structured QP) or ipopt (report: Radau '
          'collocation NLP)', choices=('qp', 'ipopt'), read_only=True, why_fixed=_BUILT),
    Param('solver', '', 'CasADi solver plugin (empty: the formulation\'s default)',
          read_only=True, why_fixed=_BUILT),
    Param('horizon_steps', DEFAULTS.horizon_steps, 'Prediction horizon in samples', (1, 10000),
          read_only=True, why_fixed=_BUILT),
    Param('level_weight', float(DEFAULTS.level_weight), 'Q: weight of (h - h_s)^2 [1/m^2]'
          + _RETUNE, (0.0, 1e12)),
    Param('flow_weight', float(DEFAULTS.flow_weight), 'W: weight of (u - u_s)^2' + _RETUNE,
          (0.0, 1e12)),
    Param('move_weight', float(DEFAULTS.move_weight), 'R: weight of (u_k - u_k-1)^2' + _RETUNE,
          (0.0, 1e12)),
    Param('max_iterations', 0, 'Solver iteration limit (0: the solver\'s default)', (0, 100000),
          read_only=True, why_fixed=_BUILT),
    Param('time_budget_s', DEFAULTS.time_budget_s, 'Wall time a solve may take [s]' + _RETUNE,
          (1e-4, 3600.0)),
    Param('failures_until_failed', DEFAULTS.failures_until_failed,
          'Failed solves in a row before the MPC reports itself failed' + _RETUNE, (1, 100000)),
    Param('offset_free', DEFAULTS.offset_free, 'Estimate levels, unmeasured outflows (Kalman '
          'filter) and unmeasured plug capacities, and control offset-free (false: the '
          'report\'s MPC on the measured levels)', read_only=True,
          why_fixed='the estimator is built with the controller at start'),
    Param('level_noise_m', DEFAULTS.level_noise_m, 'Estimator: level measurement noise '
          'standard deviation [m]', (1e-6, 10.0), read_only=True,
          why_fixed='the Kalman filter is built with it at start'),
    Param('conditions_timeout_s', 0.0, 'Real time: wall seconds to wait for a sample\'s '
          'conditions before using those in force (0: wait, as lockstep must)', (0.0, 3600.0),
          read_only=True, why_fixed='the deadline timer is set up with it'),
    STATE_FILE,
)


def rss_mb() -> float:
    """Resident memory of this process [MB] (Linux /proc)."""
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * os.sysconf('SC_PAGE_SIZE') / 1e6


class MpcNode(Node):

    def __init__(self):
        super().__init__('mpc')
        p = declare_parameters(self, PARAMETERS, {
            name: (lambda value, name=name: self.retune(name, value))
            for name in LineMpc.RETUNABLE})
        # The model is the line as the controllers model it: the plant's line parameters,
        # with the model areas (model_areas_m2: model error) as its areas.
        self.params = LineParams.from_parameters(p).model_line()
        self.limits = codec.LineLimits.of(self.params)
        settings = MpcSettings(
            horizon_steps=p['horizon_steps'], dt_min=p['dt_s'] / 60.0,
            level_weight=p['level_weight'], flow_weight=p['flow_weight'],
            move_weight=p['move_weight'], formulation=p['formulation'],
            solver=p['solver'] or None, max_iterations=p['max_iterations'] or None,
            time_budget_s=p['time_budget_s'], failures_until_failed=p['failures_until_failed'],
            offset_free=p['offset_free'], level_noise_m=p['level_noise_m'])
        self.mpc = LineMpc(self.params, settings)
        self.protocol = MpcProtocol(self.mpc, p['dt_s'], p['conditions_timeout_s'])
        self.state_file = p['state_file']
        saved = checkpoint.load(self.state_file)
        resend = self.protocol.restore(saved) if saved is not None else None
        if p['conditions_timeout_s'] > 0.0:
            # Nothing arrives from a lost supervisor: look at the deadline on the wall clock.
            self.create_timer(p['conditions_timeout_s'] / 4.0, self.answer,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.samples = 0
        self.status = None
        self.rss_start_mb = rss_mb()

        self.pub_setpoints = self.create_publisher(Float64MultiArray, contract.FLOW_SETPOINTS,
                                                   topic_qos(contract.FLOW_SETPOINTS))
        self.pub_diagnostics = self.create_publisher(Float64MultiArray, contract.MPC_DIAGNOSTICS,
                                                     topic_qos(contract.MPC_DIAGNOSTICS))
        self.pub_estimate = self.create_publisher(Float64MultiArray, contract.MPC_ESTIMATE,
                                                  topic_qos(contract.MPC_ESTIMATE))
        self.estimate_fields = contract.mpc_estimate_fields(self.params.n_tanks)
        self.pub_status = self.create_publisher(String, contract.MPC_STATUS,
                                                topic_qos(contract.MPC_STATUS))
        limits = self.limits
        for topic, unpack, store in (
                (contract.LEVELS, lambda d: codec.unpack_levels(d, limits),
                 lambda v: self.protocol.add_levels(*v)),
                (contract.APPLIED_FLOWS, lambda d: codec.unpack_flows(d, limits),
                 lambda v: self.protocol.add_applied(*v)),
                (contract.CONDITIONS, lambda d: codec.unpack_conditions(d, limits),
                 lambda c: self.protocol.add_conditions(c.t_s, c))):
            subscribe_validated(self, Float64MultiArray, topic, unpack, store, self.answer)
        self.last_result = None
        self.heartbeat = Heartbeat(self, self.state)
        self.publish_status('ok')
        if saved is not None:
            self.get_logger().warning(f'mpc: continuing from {self.state_file} (warm start)')
        if resend is not None:
            self.pub_setpoints.publish(array_msg(codec.pack_setpoints(resend[0], 0, resend[1])))
        self.get_logger().info(
            f"mpc: {settings.formulation} ({settings.solver or 'default solver'}), horizon "
            f'{settings.horizon_steps} x {p["dt_s"]:g} s, RSS {self.rss_start_mb:.0f} MB')

    def retune(self, name: str, value) -> None:
        """A changeable parameter changed: the next solve uses it (LineMpc.retune)."""
        self.mpc.retune(**{name: value})
        self.get_logger().info(f'mpc: {name} = {value:g} from the next solve')

    def publish_status(self, text: str) -> None:
        if text != self.status:
            self.status = text
            self.pub_status.publish(String(data=text))

    def state(self):
        """Heartbeat: ERROR once failed, WARN after a failed solve."""
        r = self.last_result
        if r is None:
            return contract.OK, 'idle', {}
        values = {'solve_time_s': r.solve_time_s, 'consecutive_failures': r.consecutive_failures}
        if r.failed:
            return contract.ERROR, self.status, values
        return (contract.WARN if not r.success else contract.OK), r.status, values

    def answer(self) -> None:
        """Solve and publish the newest sample, if it is the MPC's and complete."""
        reply = self.protocol.poll(time.monotonic())
        if not isinstance(reply, MpcReply):
            return
        t_s, result = reply.t_s, reply.result
        self.last_result = result
        if reply.reset:
            self.publish_status('ok')
        self.pub_setpoints.publish(array_msg(codec.pack_setpoints(t_s, 0, result.flows_kg_min)))
        if self.state_file:
            checkpoint.save(self.state_file, self.protocol.state(reply))
        self.pub_diagnostics.publish(array_msg(
            [t_s, result.solve_time_s, float(result.success), float(result.iterations),
             result.cost, float(result.fallback_used), float(result.consecutive_failures)],
            contract.MPC_DIAGNOSTIC_FIELDS))
        e = result.estimate
        if e is not None:
            self.pub_estimate.publish(array_msg(codec.pack_mpc_estimate(
                t_s, e.levels_m, e.disturbances_kg_min, e.level_variance_m2,
                e.disturbance_variance_kg2_min2, e.innovation_m, result.flow_bounds_kg_min),
                self.estimate_fields))
        if not result.success:
            self.get_logger().warning(
                f'solve failed at t = {t_s:g} s ({result.status}, {result.solve_time_s:.3f} s):'
                f' applying the last good plan ({result.consecutive_failures} in a row)')
        if result.failed:
            self.publish_status(f'failed: {result.consecutive_failures} failed solves in a '
                                f'row, last {result.status}')
        self.samples += 1
        if self.samples % 1000 == 0:
            self.get_logger().info(f'{self.samples} samples, RSS {rss_mb():.0f} MB '
                                   f'(start {self.rss_start_mb:.0f} MB)')


def main(args=None):
    from tank_mpc.qp import keep_freed_solver_memory

    def make_node() -> MpcNode:
        node = MpcNode()
        # glibc's malloc tuning is process-wide, so the library never does it on its own:
        # the node owns its process and opts in, so that the workspace hpipm allocates and
        # frees on every solve stays in the heap (see keep_freed_solver_memory).
        if node.mpc.settings.formulation == 'qp':
            tuned = keep_freed_solver_memory()
            node.get_logger().info('malloc keeps freed solver memory: '
                                   + ('yes' if tuned else 'no (mallopt unavailable or refused)'))
        return node

    return run_node(make_node, args, 'mpc_node')


if __name__ == '__main__':
    sys.exit(main())
