#!/usr/bin/env python3
"""Analyse rosbag2 bags of tank-line runs: the same outputs as simulate.py, from the bags alone.

    scripts/analyze_bag.py out/bags/src_bias --compare out/bags/src_tracking --out out/analysis

Reads each bag with an independent reader (rosbags' AnyReader, MCAP or sqlite3), rebuilds the
run record from the plant's levels (the readings and the true ones), applied flows and applied
flow maxima, the disturbances, the conditions and the events (tank_sim.recording.feed, the
same code the start script records with), and writes DIR/timeseries.csv, DIR/metrics.json and
DIR/plot.png; with the alarm node's events in the bag, DIR/alarms.json too (every annunciation
and state change the operator saw, and the KPIs: tank_alarms.kpi). The number of tanks and the
sample time come from the messages; the structure from /tank_line/structure.
"""
import argparse
from pathlib import Path
import sys

from tank_msgs_py import codec, contract
from tank_plant.model import LineParams
from tank_sim.assemble import RecordAssembler
from tank_sim.outputs import report_run
from tank_sim.recording import feed

USED = (contract.LEVELS, contract.TRUE_LEVELS, contract.DISTURBANCES, contract.APPLIED_FLOWS,
        contract.APPLIED_MAXIMA, contract.CONDITIONS,
        contract.EVENTS, contract.STRUCTURE, contract.MPC_DIAGNOSTICS, contract.ALARM_EVENTS,
        contract.ALARMS_ACTIVE)


class BagError(RuntimeError):
    pass


def read_bag(path: Path):
    """(structure, record) of one bag."""
    from rosbags.highlevel import AnyReader  # the independent reader
    from rosbags.rosbag2 import ReaderError

    if not (path / 'metadata.yaml').is_file():
        raise BagError(f'{path}: not a rosbag2 directory (no metadata.yaml)')
    messages = []
    try:
        with AnyReader([path]) as reader:
            connections = [c for c in reader.connections if c.topic in USED]
            for connection, _t, raw in reader.messages(connections=connections):
                messages.append((connection.topic, reader.deserialize(raw, connection.msgtype)))
    except ReaderError as exc:
        raise BagError(f'{path}: {exc}') from None
    levels = [m.data for topic, m in messages if topic == contract.LEVELS]
    if len(levels) < 2:
        raise BagError(f'{path}: fewer than two samples of {contract.LEVELS}')
    # The line's length from the valve feedback [t_s, q0..qN] (the levels topic carries a
    # quality per reading, and an older bag none).
    applied = [m.data for topic, m in messages if topic == contract.APPLIED_FLOWS]
    n_tanks = len(applied[0]) - 2 if applied else len(levels[0]) - 1
    stamps = sorted({float(data[0]) for data in levels})
    dt_s = stamps[1] - stamps[0]
    structures = [m.data for topic, m in messages if topic == contract.STRUCTURE]
    params = LineParams(n_tanks=n_tanks)
    limits = codec.LineLimits(n_tanks, params.q_max_kg_min, params.heights_m)
    assembler = RecordAssembler(n_tanks, dt_s)
    for topic, msg in messages:
        if topic != contract.STRUCTURE:
            data = msg.data if isinstance(msg.data, str) else [float(x) for x in msg.data]
            feed(assembler, limits, topic, data)
    structure = structures[0] if structures else 'unknown'
    record = assembler.build(structure, path.name)
    if len(record) == 0:
        raise BagError(f'{path}: no complete sample (levels, conditions and flows)')
    return structure, record


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('bag', type=Path)
    parser.add_argument('--compare', type=Path, nargs='*', default=[])
    parser.add_argument('--out', type=Path, required=True)
    parser.add_argument('--no-plot', action='store_true')
    args = parser.parse_args(argv)
    records = []
    try:
        for bag in [args.bag] + args.compare:
            structure, record = read_bag(bag)
            if any(r.structure == structure for r in records):
                record.structure = f'{structure}_{bag.name}'
            records.append(record)
            print(f'{bag}: {structure}, {record.n_tanks} tanks, {len(record)} samples of '
                  f'{record.dt_min * 60:g} s')
    except (BagError, codec.InvalidMessage) as exc:
        print(f'analyze_bag.py: {exc}', file=sys.stderr)
        return 1
    report_run(records, records[0].scenario, args.out, plot=not args.no_plot)
    return 0


if __name__ == '__main__':
    sys.exit(main())
