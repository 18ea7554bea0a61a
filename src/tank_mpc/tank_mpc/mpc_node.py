"""MPC node: one model predictive controller for the whole line (tank_mpc.controller).

``ros2 run tank_mpc mpc_node --ros-args -p formulation:=qp``

For each sample in which the supervisor's conditions name ``mpc``, it takes the levels, the
applied flows and the conditions (flow maxima, TPM and level setpoints), estimates what it
does not measure (``offset_free``, default true: tank_mpc.offset_free), solves, and
publishes the setpoints of all flows q_0..q_N, the solver's diagnostics and the estimate.
The failure policy is the pure one of ``LineMpc``: a failed or late solve applies the next
move of the last good plan; after ``failures_until_failed`` in a row the node publishes
``failed: <reason>`` on the status topic and the supervisor switches to its fallback SRC
structure (bumpless). While another structure is active the node only listens. A late solve
is one over ``time_budget_s`` of wall time, in real time only: until the line's pace says
real time, and in lockstep, time is virtual and a solve is judged by its status alone, as in
the in-process simulator (tank_mpc.controller).

Hot standby: ``-p role:=standby`` (node ``mpc_standby``) solves every sample from the same
inputs, so its warm start equals the primary's, and publishes nothing while it stands by;
it drives when the primary's setpoints for a sample are missing ``takeover_s`` after the
sample's inputs (tank_msgs_py.redundancy, as for the stations).
"""
from __future__ import annotations

import os
import sys
import time

from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String

from tank_msgs_py import codec, contract
from tank_msgs_py import checkpoint, redundancy
from tank_msgs_py.pace import FROM_PACE, sample_wall_s
from tank_msgs_py.param_table import LINE_PARAMETERS, Param, REDUNDANCY_PARAMETERS, STATE_FILE
from tank_msgs_py.ros_diagnostics import Heartbeat
from tank_msgs_py.ros_main import run_node
from tank_msgs_py.ros_messages import array_msg, subscribe_validated
from tank_msgs_py.ros_params import declare_parameters
from tank_msgs_py.ros_qos import topic_qos
from tank_msgs_py.ros_pace import follow_pace, PacedDeadline
from tank_msgs_py.ros_redundancy import PairShell
from tank_msgs_py.sync import Idle
from tank_plant.level_observer import fault_report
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
    Param('solver', '', 'Solver: for qp hpipm (called directly), hpipm_conic, piqp or osqp '
          '(CasADi plugins); for ipopt ipopt (empty: the formulation\'s default)',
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
    Param('time_budget_s', DEFAULTS.time_budget_s, 'Wall time a solve may take in real time '
          '(not in lockstep) [s]' + _RETUNE,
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
    Param('conditions_timeout_s', FROM_PACE, 'Real time: wall seconds to wait for a '
          'sample\'s conditions before using those in force (0: wait, as lockstep must; -1: '
          'half a sample from the line\'s pace, 0 in lockstep)', (FROM_PACE, 3600.0),
          read_only=True, why_fixed='a given deadline is fixed; -1 follows the pace'),
    STATE_FILE,
) + REDUNDANCY_PARAMETERS


def rss_mb() -> float:
    """Resident memory of this process [MB] (Linux /proc)."""
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * os.sysconf('SC_PAGE_SIZE') / 1e6


class MpcNode(Node):

    def __init__(self, node_name: str = 'mpc', **node_options):
        super().__init__(node_name, **node_options)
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
        # Virtual time until the pace says real time (the time budget: module docstring).
        self.mpc = LineMpc(self.params, settings, real_time=False)
        if p['takeover_s'] != 0.0:
            # A redundant pair measures each answer's lateness in real time (takeover_s given,
            # or from the pace): a cold first solve (plugin loading, allocation) would hand
            # the valves over at once. Solve once at the nominal point now; the first sample
            # resets the controller anyway.
            nominal = self.params.nominal_flows()
            self.mpc.step([self.params.h_nominal_m] * self.params.n_tanks, nominal,
                          [self.params.q_max_kg_min] * len(nominal), nominal[0],
                          [self.params.h_nominal_m] * self.params.n_tanks)
            self.mpc.reset()
        self.protocol = MpcProtocol(self.mpc, p['dt_s'])
        self.state_file = p['state_file']
        saved = checkpoint.load(self.state_file)
        resend = self.protocol.restore(saved) if saved is not None else None
        self.pair = PairShell(self, p, self.limits, saved)
        self.arbiter = self.pair.arbiter
        # Nothing arrives from a lost supervisor: the deadline is looked at on the wall clock.
        self.deadline = PacedDeadline(self, 'conditions_timeout_s', p['conditions_timeout_s'],
                                      self.protocol.set_timeout, self.answer)
        follow_pace(self, self.follow_time)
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
                 lambda stamped: self.protocol.add_conditions(*stamped))):
            subscribe_validated(self, Float64MultiArray, topic, unpack, store,
                                self.pair.after_message(self.answer),
                                on_message=self.pair.on_message)
        # The flow setpoints: the partner's answers (rules 2 and 4 of the arbiter).
        subscribe_validated(self, Float64MultiArray, contract.FLOW_SETPOINTS,
                            lambda d: codec.unpack_setpoints(d, limits), lambda _v: None,
                            on_message=lambda msg, _info: self.pair.partner_message(
                                msg, msg.data[0]))
        self.last_result = None
        self.heartbeat = Heartbeat(self, self.state)
        if self.arbiter.driving:
            self.publish_status('ok')
        if saved is not None:
            self.get_logger().warning(f'mpc: continuing from {self.state_file} (warm start)')
        if resend is not None and self.arbiter.driving:
            self.publish_setpoints(*resend)
        self.get_logger().info(
            f"mpc: {settings.formulation} ({settings.solver or 'default solver'}), horizon "
            f'{settings.horizon_steps} x {p["dt_s"]:g} s, RSS {self.rss_start_mb:.0f} MB')

    def follow_time(self, pace) -> None:
        """The line's pace: the time budget applies in real time, not in lockstep."""
        real_time = sample_wall_s(pace) is not None
        if real_time != self.mpc.real_time:
            self.mpc.real_time = real_time
            self.get_logger().info(
                f'mpc: time budget {self.mpc.settings.time_budget_s:g} s per solve'
                if real_time else 'mpc: lockstep, no time budget')

    def retune(self, name: str, value) -> None:
        """A changeable parameter changed: the next solve uses it (LineMpc.retune)."""
        self.mpc.retune(**{name: value})
        self.get_logger().info(f'mpc: {name} = {value:g} from the next solve')

    def publish_status(self, text: str) -> None:
        if text != self.status:
            self.status = text
            self.pub_status.publish(String(data=text))

    def publish_setpoints(self, t_s: float, flows) -> None:
        self.pub_setpoints.publish(array_msg(codec.pack_setpoints(t_s, 0, flows),
                                             publisher=self.get_name()))

    def state(self):
        """Heartbeat: ERROR once failed, WARN after a failed solve."""
        r = self.last_result
        if r is None:
            return contract.OK, 'idle', self.pair.values()
        values = dict(self.pair.values(), solve_time_s=r.solve_time_s,
                      consecutive_failures=r.consecutive_failures)
        if r.failed:
            return contract.ERROR, self.status, values
        if not r.success:
            return contract.WARN, r.status, values
        modes = r.estimate.reading_modes if r.estimate is not None else ()
        values['reading_modes'] = list(modes)
        faults = fault_report(modes, range(1, len(modes) + 1))
        return (contract.WARN, faults, values) if faults else (contract.OK, r.status, values)

    def answer(self) -> None:
        """Solve and publish the newest sample, if it is the MPC's and complete."""
        reply = self.protocol.poll(time.monotonic())
        if isinstance(reply, Idle):
            self.arbiter.idle(reply.t_s)
        if not isinstance(reply, MpcReply):
            return
        self.last_result = reply.result

        # The standby solved the same sample; only the member that drives publishes.
        self.pair.answer(reply.t_s, self.state_file, lambda: self.protocol.state(reply),
                         lambda: self.publish_reply(reply))
        self.samples += 1
        if self.samples % 1000 == 0:
            self.get_logger().info(f'{self.samples} samples, RSS {rss_mb():.0f} MB '
                                   f'(start {self.rss_start_mb:.0f} MB)')

    def publish_reply(self, reply: MpcReply) -> None:
        """Setpoints, diagnostics and status of a sample this member drives."""
        t_s, result = reply.t_s, reply.result
        if reply.reset or self.status is None:
            self.publish_status('ok')
        self.publish_setpoints(t_s, result.flows_kg_min)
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


def main(args=None):
    from tank_mpc.process_memory import keep_freed_solver_memory

    name = redundancy.member_name('mpc', redundancy.role_in_args(
        sys.argv if args is None else args))

    def make_node() -> MpcNode:
        node = MpcNode(name)
        # glibc's malloc tuning is process-wide, so the library never does it on its own:
        # the node owns its process and opts in, so that the workspace a CasADi conic solver
        # allocates and frees on every solve stays in the heap (see keep_freed_solver_memory;
        # hpipm called directly keeps its workspace and needs none of it).
        settings = node.mpc.settings
        if settings.formulation == 'qp' and settings.solver_name != 'hpipm':
            tuned = keep_freed_solver_memory()
            node.get_logger().info('malloc keeps freed solver memory: '
                                   + ('yes' if tuned else 'no (mallopt unavailable or refused)'))
        return node

    return run_node(make_node, args, 'mpc_node')


if __name__ == '__main__':
    sys.exit(main())
