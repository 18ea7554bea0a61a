"""The alarm node over DDS: the line's alarms as the simulator has them, and the operator's
commands as ``ros2 topic pub`` sends them.

* A lockstep run (run_system.py, recorded) of the stuck transmitter: its alarms.json (the
  alarm node's events, recorded by the start script) has simulate.py's process alarms, event
  for event, and analyze_bag.py finds the same alarms, and the same metrics (the true levels,
  not the stuck readings), in the bag.
* The alarm node alone, fed a tank above HH by this test: acknowledge, shelve and the
  shelving's expiry change the states as ISA-18.2 says, each logged with its sender; a
  malformed or unknown command is refused on the command log with its reason and changes
  nothing.
"""
import json

import pytest
from std_msgs.msg import Float64MultiArray

from cli_helpers import cli_environment, ros2
from system_helpers import LevelsWatcher, node_process, run_script
from tank_alarms.table import BY_KIND, NODE
from tank_msgs_py import codec, contract
from tank_msgs_py.ros_qos import topic_qos
from tank_plant.model import LineParams

pytestmark = pytest.mark.slow

PARAMS = LineParams()
DT_S = 10.0
WAIT_S = 30.0


def test_lockstep_alarms_equal_the_simulators_and_the_bags(tmp_path):
    args = ['--structure', 'src_tracking', '--scenario', 'q3_plug_sensor_stuck',
            '--duration', 40, '--no-plot']
    run_script('run_system.py', *args, '--out', tmp_path / 'system', '--record',
               tmp_path / 'bag')
    run_script('simulate.py', *args, '--out', tmp_path / 'sim')
    run_script('analyze_bag.py', tmp_path / 'bag', '--out', tmp_path / 'analysis', '--no-plot')
    system, sim, bag = (json.loads((tmp_path / d / 'alarms.json').read_text())
                        for d in ('system', 'sim', 'analysis'))
    announced = [(e['id'], e['state']) for e in sim['alarms'] if e['state'] == 'unacknowledged']
    assert announced == [('tpm_moved', 'unacknowledged'),
                         ('transmitter_bad:2', 'unacknowledged')], sim['alarms']
    assert process_alarms(system) == sim['alarms']
    assert bag['alarms'] == system['alarms']
    assert {k: v for k, v in bag.items() if k != 'structure'} == \
        {k: v for k, v in system.items() if k != 'structure'}
    metrics = [json.loads((tmp_path / d / 'metrics.json').read_text())['src_tracking']
               for d in ('system', 'analysis')]
    # The bag's record takes the true levels: a transmitter stuck at 0 m is no deviation.
    assert metrics[1]['max_abs_level_dev_m'] == metrics[0]['max_abs_level_dev_m']
    assert max(metrics[1]['max_abs_level_dev_m']) < 0.1


def process_alarms(alarms):
    """The events of ``alarms`` (an alarms.json) that are not about a node of the line.

    The simulator has no nodes, so it has none of their alarms. A node's health is judged on
    the wall clock (no heartbeat for 4 of its periods: tank_supervisor.health), which a
    lockstep run does not pace: a node starved of CPU for 2 s on a loaded machine is
    node_lost, truly, while the process alarms stay the same (seen once in a clean-clone
    suite run, a station of this run not heard for 2.15 s at 20.8 min).
    """
    return [e for e in alarms['alarms'] if BY_KIND[e['kind']].scope != NODE]


class FedAlarmNode:
    """The alarm node alone, with this test as its line: samples of given levels."""

    def __init__(self, tmp_path):
        self.proc = node_process('alarms', 'tank_alarms', 'alarm_node', {}, tmp_path)
        self.watcher = LevelsWatcher(topics=(contract.ALARM_EVENTS, contract.COMMAND_LOG,
                                             contract.ALARMS_ACTIVE))
        node = self.watcher.node
        self.pubs = {t: node.create_publisher(Float64MultiArray, t, topic_qos(t))
                     for t in (contract.LEVELS, contract.APPLIED_FLOWS, contract.CONDITIONS)}
        self.k = 0

    def __enter__(self):
        self.proc.start()
        assert self.watcher.spin_until(lambda: all(
            p.get_subscription_count() for p in self.pubs.values()) and self.active() is not
            None, WAIT_S), self.proc.output()
        return self

    def __exit__(self, *exc):
        self.watcher.close()
        self.proc.stop()

    def events(self):
        return [json.loads(t) for t in self.watcher.received[contract.ALARM_EVENTS]]

    def verdicts(self):
        return [json.loads(t) for t in self.watcher.received[contract.COMMAND_LOG]]

    def active(self):
        lists = self.watcher.received[contract.ALARMS_ACTIVE]
        return json.loads(lists[-1])['alarms'] if lists else None

    def samples(self, levels, count, flows=None):
        """Publish ``count`` samples of ``levels`` and ``flows`` (default nominal; nominal
        conditions); return once the node has judged the last (its list is as of it)."""
        for _ in range(count):
            t_s = self.k * DT_S
            self.k += 1
            for topic, data in (
                    (contract.CONDITIONS, codec.pack_conditions(
                        t_s, 'src_tracking', 4500.0, PARAMS.default_flow_maxima(),
                        PARAMS.nominal_levels())),
                    (contract.APPLIED_FLOWS, codec.pack_flows(
                        t_s, flows or PARAMS.nominal_flows())),
                    (contract.LEVELS, codec.pack_levels(t_s, levels))):
                self.pubs[topic].publish(Float64MultiArray(data=data))
        last = (self.k - 1) * DT_S
        assert self.watcher.spin_until(lambda: self.judged(last), WAIT_S), \
            f'sample t = {last:g} s not judged: {self.proc.output()}'

    def judged(self, t_s):
        lists = self.watcher.received[contract.ALARMS_ACTIVE]
        newest = json.loads(lists[-1])['t_s'] if lists else None
        return newest is not None and newest >= t_s - 1e-6

    def command(self, text):
        """``ros2 topic pub`` the alarm command; the node's verdict on it."""
        before = len(self.verdicts())
        result = ros2(cli_environment(), 'topic', 'pub', '--once', '-w', '1',
                      contract.CMD_ALARM, 'std_msgs/msg/String', json.dumps({'data': text}))
        assert result.returncode == 0, result.stderr
        assert self.watcher.spin_until(lambda: len(self.verdicts()) > before, WAIT_S), text
        return self.verdicts()[-1]


def states_of(events, name):
    return [(e['state'], e['by']) for e in events if e['id'] == name]


def test_operator_commands_over_dds_follow_the_standard(tmp_path):
    with FedAlarmNode(tmp_path) as line:
        # Tank 3 above HH (7.2 m) and H (6 m) from the first sample (a jump to it later is a
        # reading no tank can make: a spike, which suppresses its level alarms).
        line.samples([4.0, 4.0, 7.5], 4)
        assert line.watcher.spin_until(lambda: states_of(line.events(), 'level_hh:3'),
                                       WAIT_S), line.events()
        assert states_of(line.events(), 'level_hh:3') == [('unacknowledged', None)]
        listed = line.active()
        assert [a['id'] for a in listed][:2] == ['level_hh:3', 'level_h:3'], listed
        # The events and the list are two topics: every listed alarm's annunciation in
        # before what follows is compared with them (under load one was still in flight).
        assert line.watcher.spin_until(lambda: {a['id'] for a in line.active()} <= {
            e['id'] for e in line.events()}, WAIT_S), (line.active(), line.events())

        # Malformed or unknown: refused with the reason, nothing changes.
        before = (line.active(), line.events())
        for text, reason in (('ack level_hh:3', 'who sends it: by NAME'),
                             ('ack level_hh:9 by ana', "no alarm 'level_hh:9' on this line"),
                             ('shelve level_h:3 forever by ana', 'is not a number of minutes')):
            verdict = line.command(text)
            assert (verdict['topic'], verdict['accepted']) == (contract.CMD_ALARM, False), \
                verdict
            assert reason in verdict['text'], verdict
        line.samples([4.0, 4.0, 7.5], 1)        # judged since: still as before
        assert line.active()[:2] == before[0][:2], (line.active(), before[0])
        assert line.events() == before[1], 'no state changed'

        # Acknowledge: acknowledged, by whom; shelve for 1 min: shelved, and at the
        # expiry (6 samples later, the tank still high) annunciated again.
        assert line.command('ack level_hh:3 by ana')['accepted']
        assert line.watcher.spin_until(
            lambda: states_of(line.events(), 'level_hh:3')[-1] == ('acknowledged', 'ana'),
            WAIT_S), line.events()
        assert line.command('shelve level_h:3 1 by bo')['accepted']
        assert line.watcher.spin_until(
            lambda: states_of(line.events(), 'level_h:3')[-1] == ('shelved', 'bo'), WAIT_S)
        line.samples([4.0, 4.0, 7.5], 7)
        assert line.watcher.spin_until(
            lambda: states_of(line.events(), 'level_h:3')[-1] == ('unacknowledged', None),
            WAIT_S), line.events()
        expired = [e for e in line.events() if e['id'] == 'level_h:3'][-1]
        assert expired['text'].startswith('shelving expired'), expired
        shelved_at = [e for e in line.events() if e['id'] == 'level_h:3'
                      and e['state'] == 'shelved'][0]['t_min']
        assert expired['t_min'] - shelved_at == pytest.approx(1.0, abs=DT_S / 60.0 + 1e-9)

        # Back below HH, 1 cm a sample, as tank 3's outflow 3016 kg/min above its inflow
        # makes it fall (the mass balance the node checks readings against): the latched HH
        # alarm stays until reset; acknowledged: normal.
        fall_m = 0.01
        outflow = 4500.0 + fall_m * PARAMS.rho_kg_m3 * PARAMS.areas_m2[2] / (DT_S / 60.0)
        for j in range(1, 61):         # to 6.9 m: below HH by more than its deadband
            line.samples([4.0, 4.0, 7.5 - fall_m * j], 1, [4500.0] * 3 + [outflow])
        assert line.watcher.spin_until(
            lambda: states_of(line.events(), 'level_hh:3')[-1][0] == 'latched', WAIT_S)
        assert line.command('ack level_hh:3 by ana')['accepted']
        assert line.watcher.spin_until(
            lambda: states_of(line.events(), 'level_hh:3')[-1] == ('normal', 'ana'), WAIT_S)
    # Every change is logged with who made it.
    log = line.proc.output()
    assert 'alarm level_hh:3 (high) acknowledged by ana' in log, log
    assert 'alarm level_h:3 (medium) shelved by bo' in log, log
