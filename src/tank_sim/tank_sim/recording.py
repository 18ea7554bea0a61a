"""Turning the system's topics into a run record: live (start script) or from a bag.

:func:`feed` is the one place that maps a contract topic to the record assembler, so a run
recorded live and the same run read back from a bag give the same record. Pure apart from
taking message ``data`` (a list of floats or a string): rclpy is only in the node below.
"""
from __future__ import annotations

import json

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
                   contract.CMD_LEVEL_SETPOINT, contract.CMD_SENSOR, contract.CMD_DRIVE,
                   contract.COMMAND_LOG, contract.FALLBACK, contract.CMD_ALARM,
                   contract.ALARM_EVENTS, contract.ALARMS_ACTIVE, contract.PACE)


def recorded_topics(n_tanks: int) -> list:
    """Every topic a bag of a line of ``n_tanks`` tanks records: RECORDED_TOPICS and each
    station's demand topic (its telemetry)."""
    return list(RECORDED_TOPICS) + [contract.tank_topic(i) for i in range(1, n_tanks + 1)]


def feed(assembler: RecordAssembler, limits: codec.LineLimits, topic: str, data) -> None:
    """Add one message of ``topic`` to ``assembler``; raises codec.InvalidMessage if bad."""
    if topic == contract.LEVELS:
        assembler.add_levels(*codec.unpack_levels(data, limits))
    elif topic == contract.TRUE_LEVELS:
        assembler.add_true_levels(*codec.unpack_true_levels(data, limits))
    elif topic == contract.DISTURBANCES:
        d = codec.unpack_disturbances(data, limits)
        assembler.add_disturbances(d.t_s, d.leaks_kg_min)
    elif topic == contract.APPLIED_FLOWS:
        assembler.add_applied(*codec.unpack_flows(data, limits))
    elif topic == contract.APPLIED_MAXIMA:
        assembler.add_maxima(*codec.unpack_flows(data, limits, contract.APPLIED_MAXIMA))
    elif topic == contract.CONDITIONS:
        t_s, c = codec.unpack_conditions(data, limits)
        assembler.add_conditions(t_s, c.flow_maxima, c.tpm_setpoint, c.level_setpoints)
    elif topic == contract.EVENTS:
        assembler.add_event(codec.unpack_event(data, limits))
    elif topic == contract.ALARM_EVENTS:
        event = json.loads(data)
        if not isinstance(event, dict) or not {'t_min', 'id', 'state'} <= set(event):
            raise codec.InvalidMessage(f'{topic}: not an alarm event: {data!r}')
        assembler.add_alarm_event(event)
    elif topic == contract.ALARMS_ACTIVE:
        assembler.alarm_system = True
    elif topic == contract.MPC_DIAGNOSTICS:
        values = list(data)
        if len(values) == len(contract.MPC_DIAGNOSTIC_FIELDS):
            assembler.add_diagnostic('mpc_solve_time_s', values[0], values[1])


#: A recorder has written all it was sent once its message count has not changed for this
#: long [s of wall time] after the run, as its own heartbeats report it (at the line's
#: heartbeat period, 0.05 s at x60 and 0.5 s in lockstep: then the first beat that repeats
#: the count): local delivery takes milliseconds, so nothing is on its way to it by then.
RECORDER_QUIET_S = 0.2


class RecorderDrain:
    """When a recorder may be stopped after a run: every message sent to it written (pure).

    The coordinator's own record is complete when the run ends, but the last sample's
    messages can still be on their way to the recorder, a process of its own; stopping it
    then lost them (seen in CI: a bag without the last conditions and disturbances). Fed the
    recorder's heartbeats (wall time, message count), :meth:`drained` holds once a beat at
    least ``quiet_s`` after the end and after the count last changed shows the same count.
    """

    def __init__(self, quiet_s: float = RECORDER_QUIET_S):
        self.quiet_s = quiet_s
        self.count = None
        self.changed_s = float('-inf')
        self.heard_s = float('-inf')

    def heard(self, now_s: float, count) -> None:
        """A heartbeat of the recorder at wall time ``now_s`` reporting ``count`` messages."""
        if count != self.count:
            self.count = count
            self.changed_s = now_s
        self.heard_s = max(self.heard_s, now_s)

    def drained(self, end_s: float) -> bool:
        """True once the count has been quiet for ``quiet_s`` after the run ended at
        ``end_s`` (both on the same wall clock)."""
        return self.heard_s - max(self.changed_s, end_s) >= self.quiet_s
