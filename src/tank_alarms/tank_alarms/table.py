"""The line's alarms as data: one row per alarm kind (pure, no rclpy).

Each row is what an alarm rationalisation (ISA-18.2 section 8, EEMUA 191) writes down for an
alarm: what it watches and its limit, its priority, the deadband and the on/off delays that
keep it from chattering, whether it latches, and the consequence of not acting and the
operator's response. :mod:`tank_alarms.line_alarms` evaluates the rows every sample;
docs/alarms.md is the table for people.

Limits follow the tanks' physics (the line's heights, the level setpoints, the net flow the
valves deliver); the priority follows the consequence and the time the operator has
(ISA-18.2 section 9.3): **high** for a tank about to overflow or run dry (minutes, product
lost or a pump running dry), **medium** for what will become that if nobody acts within tens of
minutes or for a loss of the control system's redundancy, **low** for what needs a look
within the shift.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional, Tuple

from tank_msgs_py.contract import COMMAND_LOG, HEALTH

LOW, MEDIUM, HIGH = 'low', 'medium', 'high'
PRIORITIES = (LOW, MEDIUM, HIGH)

#: The alarm states (ISA-18.2 figure 5), as alarms.json and the alarm topics name them.
NORMAL = 'normal'
UNACKNOWLEDGED = 'unacknowledged'
ACKNOWLEDGED = 'acknowledged'
RTN_UNACKNOWLEDGED = 'rtn_unacknowledged'
LATCHED = 'latched'
SHELVED = 'shelved'
SUPPRESSED = 'suppressed'
OUT_OF_SERVICE = 'out_of_service'
STATES = (NORMAL, UNACKNOWLEDGED, ACKNOWLEDGED, RTN_UNACKNOWLEDGED, LATCHED, SHELVED,
          SUPPRESSED, OUT_OF_SERVICE)
#: The states an acknowledgement acts on (a latched alarm's is its reset).
ACKNOWLEDGEABLE = (UNACKNOWLEDGED, RTN_UNACKNOWLEDGED, LATCHED)

#: The alarm kinds (alarms.json ``kind``).
LEVEL_HH, LEVEL_H, LEVEL_L, LEVEL_LL = 'level_hh', 'level_h', 'level_l', 'level_ll'
DEVIATION = 'deviation'
OVERFLOW_PREDICTED, DRY_PREDICTED = 'overflow_predicted', 'dry_predicted'
TRANSMITTER_BAD = 'transmitter_bad'
TPM_MOVED = 'tpm_moved'
NODE_LOST = 'node_lost'
MPC_FALLBACK = 'mpc_fallback'
COMMAND_REFUSED = 'command_refused'

#: Where an alarm lives: one per tank, one per node of the line, or one for the line.
TANK, NODE, LINE = 'tank', 'node', 'line'
#: How its condition is judged: a value against a limit from above or below, a yes/no
#: condition, or an event (true at one sample: annunciated, and at once returned to normal).
ABOVE, BELOW, CONDITION, EVENT = 'above', 'below', 'condition', 'event'


@dataclass(frozen=True)
class AlarmDef:
    """One row of the alarm table."""

    kind: str
    scope: str               # TANK, NODE or LINE
    judged: str              # ABOVE, BELOW, CONDITION or EVENT
    priority: str            # LOW, MEDIUM or HIGH
    #: ABOVE/BELOW: the limit, in the unit of the watched value (``unit``), and the
    #: deadband it must come back inside before the alarm clears.
    limit: Optional[float]
    deadband: float
    unit: str
    #: The condition must hold this many samples in a row before the alarm comes (on) and be
    #: gone this many in a row before it goes (off): 0 is at once.
    on_delay_samples: int
    off_delay_samples: int
    #: A latched alarm stays annunciated after its condition clears until acknowledged.
    latching: bool
    watches: str
    consequence: str
    response: str


#: Fractions of a tank's height for the absolute level alarms, and their deadband (2 % of the
#: range: 0.16 m on the line's 8 m tanks, some ten times the noise of a level transmitter).
HH_FRACTION, H_FRACTION, L_FRACTION, LL_FRACTION = 0.9, 0.75, 0.25, 0.1
LEVEL_DEADBAND = 0.02

ALARM_TABLE: Tuple[AlarmDef, ...] = (
    AlarmDef(LEVEL_HH, TANK, ABOVE, HIGH, HH_FRACTION, LEVEL_DEADBAND,
             'fraction of the tank height',
             0, 2, True,
             'the level reading (a trusted one: a bad transmitter suppresses it)',
             'the tank overflows within minutes: product lost to the drain',
             'cut the inflow: lower the TPM setpoint, check the tank\'s outlet valve and the '
             'pipe below it for a plug'),
    AlarmDef(LEVEL_H, TANK, ABOVE, MEDIUM, H_FRACTION, LEVEL_DEADBAND,
             'fraction of the tank height',
             1, 2, False,
             'the level reading',
             'the tank heads for HH and an overflow if the imbalance stays',
             'find the bottleneck below the tank (its outlet at its maximum?) and bring the '
             'throughput to it'),
    AlarmDef(LEVEL_L, TANK, BELOW, MEDIUM, L_FRACTION, LEVEL_DEADBAND,
             'fraction of the tank height',
             1, 2, False,
             'the level reading',
             'the tank heads for LL and runs dry if the imbalance stays',
             'find the restriction above the tank (its inlet at its maximum?) and bring the '
             'throughput to it'),
    AlarmDef(LEVEL_LL, TANK, BELOW, HIGH, LL_FRACTION, LEVEL_DEADBAND,
             'fraction of the tank height',
             0, 2, True,
             'the level reading',
             'the tank runs dry within minutes: the pump below it cavitates',
             'cut the outflow: lower the TPM setpoint or close the tank\'s outlet'),
    AlarmDef(DEVIATION, TANK, ABOVE, LOW, 0.5, 0.1, 'm from the level setpoint',
             3, 3, False,
             '|reading - level setpoint|',
             'the level control is not holding its setpoint: a disturbance larger than it '
             'can take, or a loop in manual',
             'check the tank\'s station on /diagnostics and the flows around the tank'),
    AlarmDef(OVERFLOW_PREDICTED, TANK, BELOW, MEDIUM, 15.0, 5.0,
             'min until the tank is full', 2, 3, False,
             'the time to full at the present net inflow: (height - level estimate) / rate, '
             'the rate from the flows the valves deliver and the estimated unmeasured outflow',
             'the tank overflows when the time runs out',
             'bring the inflow down to the outflow: the outlet is at a limit (a plug?)'),
    AlarmDef(DRY_PREDICTED, TANK, BELOW, MEDIUM, 15.0, 5.0,
             'min until the tank is empty', 2, 3, False,
             'the time to empty at the present net outflow (as overflow_predicted)',
             'the tank runs dry when the time runs out',
             'bring the outflow down to the inflow: the inlet is at a limit (a plug?)'),
    AlarmDef(TRANSMITTER_BAD, TANK, CONDITION, LOW, None, 0.0, '-', 1, 3, False,
             'the level reading\'s verdict (tank_plant.level_observer: lost, stuck, frozen or '
             'spike); while bad, the tank\'s level alarms are suppressed by design',
             'the tank is controlled on its estimate; its level alarms are blind',
             'have the transmitter checked; the station holds the level on its estimate'),
    AlarmDef(TPM_MOVED, LINE, EVENT, LOW, None, 0.0, '-', 1, 0, False,
             'the bottleneck: the flow with the lowest capacity (the TPM setpoint for q0, '
             'each pipe\'s maximum), which the throughput manipulator moves to',
             'the line\'s throughput is set elsewhere than before',
             'confirm the new bottleneck; plan its removal (a plug) or accept the capacity'),
    AlarmDef(NODE_LOST, NODE, CONDITION, MEDIUM, None, 0.0, '-', 0, 0, False,
             f'the line\'s health ({HEALTH}): a node stale or in error, or the '
             'supervisor\'s conditions missing while samples go on',
             'a control function runs on its substitute (a standby, held demands or '
             'conditions) or not at all',
             'check the node\'s host and process; the line respawns it'),
    AlarmDef(MPC_FALLBACK, LINE, EVENT, MEDIUM, None, 0.0, '-', 0, 0, False,
             'the supervisor\'s fallback from the MPC to its SRC structure',
             'the line runs on SRC: bigger level swings, slower bottleneck moves',
             'find why the MPC failed (its status, its host); switch back when fixed'),
    AlarmDef(COMMAND_REFUSED, LINE, EVENT, LOW, None, 0.0, '-', 0, 0, False,
             f'the supervisor\'s verdict on each command ({COMMAND_LOG})',
             'a command someone sent did nothing',
             'read the reason on the command log and send it again, corrected'),
)

KINDS: Tuple[str, ...] = tuple(row.kind for row in ALARM_TABLE)
BY_KIND: Dict[str, AlarmDef] = {row.kind: row for row in ALARM_TABLE}


def alarm_id(kind: str, where=None) -> str:
    """The name of one alarm: ``level_hh:2`` (tank 2), ``node_lost:src_tank_2``, ``tpm_moved``."""
    return kind if where is None else f'{kind}:{where}'
