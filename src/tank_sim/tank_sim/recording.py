"""Turning the system's topics into a run record: live (start script) or from a bag.

:func:`feed` is the one place that maps a contract topic to the record assembler, so a run
recorded live and the same run read back from a bag give the same record. Pure apart from
taking message ``data`` (a list of floats or a string): rclpy is only in the node below.
"""
from __future__ import annotations

from tank_msgs_py import codec, contract
from tank_sim.assemble import RecordAssembler

#: Topics a record is made of (what `run_system.py --record` and analysis need).
RECORDED_TOPICS = (contract.CLOCK_TOPIC, contract.LEVELS, contract.TRUE_LEVELS,
                   contract.APPLIED_FLOWS, contract.APPLIED_MAXIMA, contract.DISTURBANCES,
                   contract.CMD_LEAK,
                   contract.CONDITIONS, contract.EVENTS, contract.STRUCTURE,
                   contract.FLOW_SETPOINTS, contract.MPC_DIAGNOSTICS, contract.MPC_STATUS,
                   contract.MPC_ESTIMATE,
                   contract.CMD_STRUCTURE, contract.CMD_FLOW_MAX, contract.CMD_TPM_SETPOINT,
                   contract.CMD_LEVEL_SETPOINT, contract.CMD_DRIVE)


def feed(assembler: RecordAssembler, limits: codec.LineLimits, topic: str, data) -> None:
    """Add one message of ``topic`` to ``assembler``; raises codec.InvalidMessage if bad."""
    if topic == contract.LEVELS:
        assembler.add_levels(*codec.unpack_levels(data, limits))
    elif topic == contract.TRUE_LEVELS:
        assembler.add_true_levels(*codec.unpack_levels(data, limits, contract.TRUE_LEVELS))
    elif topic == contract.DISTURBANCES:
        d = codec.unpack_disturbances(data, limits)
        assembler.add_disturbances(d.t_s, d.leaks_kg_min)
    elif topic == contract.APPLIED_FLOWS:
        assembler.add_applied(*codec.unpack_flows(data, limits))
    elif topic == contract.APPLIED_MAXIMA:
        assembler.add_maxima(*codec.unpack_flows(data, limits, contract.APPLIED_MAXIMA))
    elif topic == contract.CONDITIONS:
        c = codec.unpack_conditions(data, limits)
        assembler.add_conditions(c.t_s, c.flow_maxima, c.tpm_setpoint, c.level_setpoints)
    elif topic == contract.EVENTS:
        assembler.add_event(codec.unpack_event(data, limits))
    elif topic == contract.MPC_DIAGNOSTICS:
        values = list(data)
        if len(values) == len(contract.MPC_DIAGNOSTIC_FIELDS):
            assembler.add_diagnostic('mpc_solve_time_s', values[0], values[1])
