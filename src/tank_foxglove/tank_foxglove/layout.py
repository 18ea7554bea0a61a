"""The Foxglove layout of the tank line, built from the topic contract (pure: no rclpy).

``scripts/make_foxglove_layout.py`` writes it to ``docs/foxglove_layout.json`` (3 tanks; any
N with ``--tanks``). It is the app's own layout file format (what *Export layout* writes
and *Import layout* reads): panel configurations by id and a mosaic tree of splits and tabs.

Tab *Line*: levels against their setpoints (measured ``h_i``, true ``h_i_true`` and
``h_i_sp`` [m]); flows against the
maxima the plant applied (``q_j``, ``q_j_max`` [kg/min]); the TPM setpoint with the inflow
``q0`` and the outflow ``qN`` [kg/min]; the active structure (its code in the conditions,
and the name); the line's health (``/tank_line/health``). Tab *Alarms*: the alarm list
(``/tank_line/alarms/active``, the most urgent first), the newest alarm events, and Publish
panels that acknowledge all and send any alarm command. Tab *Commands*: one Publish panel
per operator command, prefilled with an example (a plug, a leak, a structure switch, a TPM
and a level setpoint, the start of a held line), which the bridge checks and forwards.

Every series is plotted against the receive time, which the bridge sets to the simulated
time of the newest ``/clock`` tick.
"""
from __future__ import annotations

import json
from typing import Dict, List

from tank_msgs_py import contract


def label(field: str) -> str:
    """A contract field as a legend: ``h1_sp_m`` -> ``h1_sp [m]``."""
    column = contract.column_name(field)
    unit = field[len(column) + 1:].replace('kg_min', 'kg/min')
    return f'{column} [{unit}]' if unit else column


def series(topic: str, fields: List[str], field: str) -> dict:
    """A plot series: ``field`` of the Float64MultiArray on ``topic`` laid out as ``fields``."""
    return {'value': f'{topic}.data[{fields.index(field)}]', 'enabled': True,
            'timestampMethod': 'receiveTime', 'label': label(field)}


def plot(title: str, paths: List[dict]) -> dict:
    return {'foxglovePanelTitle': title, 'paths': paths, 'showLegend': True,
            'legendDisplay': 'floating', 'showPlotValuesInLegend': True, 'isSynced': True,
            'xAxisVal': 'timestamp', 'showXAxisLabels': True, 'showYAxisLabels': True}


def publish(title: str, topic: str, value: dict) -> dict:
    row = contract.find_topic(topic)
    return {'foxglovePanelTitle': title, 'topicName': topic,
            'datatype': row.type, 'buttonText': f'Publish {title}',
            'buttonTooltip': f'{topic}: checked by the bridge, applied by the {row.subscribers}'
                             f': {row.description}', 'advancedView': True,
            'value': json.dumps(value, indent=2)}


def split(first, second, direction: str, percentage: float = 50.0) -> dict:
    return {'first': first, 'second': second, 'direction': direction,
            'splitPercentage': percentage}


def layout(n_tanks: int) -> Dict[str, object]:
    """The layout of a line of ``n_tanks`` tanks (the app's layout file, as a dict)."""
    if n_tanks < 1:
        raise ValueError(f'a line has at least one tank, not {n_tanks}')
    levels, flows = contract.levels_fields(n_tanks), contract.flows_fields(n_tanks)
    true_levels = contract.true_levels_fields(n_tanks)
    maxima, conditions = contract.maxima_fields(n_tanks), contract.conditions_fields(n_tanks)
    tanks, pipes = range(1, n_tanks + 1), range(n_tanks + 1)
    config = {
        'Plot!levels': plot('Levels (measured, true) against setpoints [m]', [
            s for i in tanks for s in (
                series(contract.LEVELS, levels, f'h{i}_m'),
                series(contract.TRUE_LEVELS, true_levels, f'h{i}_true_m'),
                series(contract.CONDITIONS, conditions, f'h{i}_sp_m'))]),
        'Plot!flows': plot('Flows against the applied maxima [kg/min]', [
            s for j in pipes for s in (
                series(contract.APPLIED_FLOWS, flows, f'q{j}_kg_min'),
                series(contract.APPLIED_MAXIMA, maxima, f'q{j}_max_kg_min'))]),
        'Plot!tpm': plot('Throughput: TPM setpoint, inflow, outflow [kg/min]', [
            series(contract.CONDITIONS, conditions, 'tpm_setpoint_kg_min'),
            series(contract.APPLIED_FLOWS, flows, 'q0_kg_min'),
            series(contract.APPLIED_FLOWS, flows, f'q{n_tanks}_kg_min')]),
        'StateTransitions!structure': {
            'foxglovePanelTitle': 'Structure code (' + ', '.join(
                f'{s.code} {s.value}' for s in contract.Structure) + ')',
            'paths': [dict(series(contract.CONDITIONS, conditions, 'structure_code'),
                           label='structure')],
            'isSynced': True},
        'RawMessages!structure': {'foxglovePanelTitle': 'Active structure',
                                  'topicPath': f'{contract.STRUCTURE}.data',
                                  'expansion': 'all'},
        'DiagnosticSummary!health': {'foxglovePanelTitle': 'Line health',
                                     'topicToRender': contract.HEALTH, 'minLevel': 0,
                                     'pinnedIds': [], 'hardwareIdFilter': '',
                                     'sortByLevel': True},
        'Publish!flow_max': publish('plug', contract.CMD_FLOW_MAX,
                                    {'data': [n_tanks, 3500.0]}),
        'Publish!structure': publish('structure', contract.CMD_STRUCTURE,
                                     {'data': contract.Structure.SRC_TRACKING.value}),
        'Publish!leak': publish('leak (unmeasured)', contract.CMD_LEAK, {'data': [1, 300.0]}),
        'Publish!sensor': publish('transmitter fault (unmeasured: TANK MODE [VALUE])',
                                  contract.CMD_SENSOR, {'data': '2 stuck 0.0'}),
        'Publish!tpm': publish('TPM setpoint', contract.CMD_TPM_SETPOINT, {'data': 6000.0}),
        'Publish!level': publish('level setpoint', contract.CMD_LEVEL_SETPOINT,
                                 {'data': [1, 4.0]}),
        'Publish!start': publish('start (run_system.py --hold)', contract.CMD_START, {}),
        'Publish!drive': publish('hand the valves to (hot standby)', contract.CMD_DRIVE,
                                 {'data': 'src_tank_2'}),
        'RawMessages!alarms': {'foxglovePanelTitle': 'Alarms (most urgent first)',
                               'topicPath': f'{contract.ALARMS_ACTIVE}.data',
                               'expansion': 'all'},
        'RawMessages!alarm_events': {'foxglovePanelTitle': 'Alarm events (newest)',
                                     'topicPath': f'{contract.ALARM_EVENTS}.data',
                                     'expansion': 'all'},
        'Publish!ack_all': publish('acknowledge all', contract.CMD_ALARM,
                                   {'data': 'ack all by operator'}),
        'Publish!alarm': publish('alarm command (ack / shelve / unshelve / out_of_service / '
                                 'in_service ALARM [MINUTES] by NAME)', contract.CMD_ALARM,
                                 {'data': 'shelve tpm_moved 30 by operator'}),
    }
    line = split(
        split('Plot!levels', 'Plot!flows', 'column'),
        split(split('Plot!tpm', split('StateTransitions!structure', 'RawMessages!structure',
                                      'row', 75.0), 'column', 60.0),
              'DiagnosticSummary!health', 'column', 60.0),
        'row', 60.0)
    commands = split(split('Publish!flow_max', split('Publish!leak', 'Publish!structure', 'row'),
                           'row', 33.0),
                     split(split('Publish!tpm', 'Publish!drive', 'row'),
                           split('Publish!level', split('Publish!sensor', 'Publish!start', 'row'),
                                 'row'), 'row'), 'column')
    alarms = split(split('RawMessages!alarms', 'RawMessages!alarm_events', 'column', 60.0),
                   split('Publish!ack_all', 'Publish!alarm', 'column'), 'row', 65.0)
    config['Tab!main'] = {'activeTabIdx': 0, 'tabs': [{'title': 'Line', 'layout': line},
                                                      {'title': 'Alarms', 'layout': alarms},
                                                      {'title': 'Commands',
                                                       'layout': commands}]}
    return {'configById': config, 'globalVariables': {}, 'userNodes': {},
            'playbackConfig': {'speed': 1.0}, 'layout': 'Tab!main'}


def layout_json(n_tanks: int) -> str:
    """:func:`layout` as the text of the file (stable: sorted keys, 2-space indents)."""
    return json.dumps(layout(n_tanks), indent=2, sort_keys=True) + '\n'
