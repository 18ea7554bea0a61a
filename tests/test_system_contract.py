"""The topic contract: docs/topics.md is generated from it, and nodes spell no topic twice."""
from pathlib import Path
import re
import runpy

from tank_msgs_py import contract

ROOT = Path(__file__).resolve().parent.parent


def test_topics_doc_is_up_to_date():
    render = runpy.run_path(str(ROOT / 'scripts' / 'make_topics_doc.py'))['render']
    assert (ROOT / 'docs' / 'topics.md').read_text() == render(), (
        'docs/topics.md is stale: run scripts/make_topics_doc.py')


def test_every_topic_has_type_qos_and_units():
    names = [t.name for t in contract.TOPICS]
    assert len(names) == len(set(names)), 'a topic appears twice in the contract'
    for topic in contract.TOPICS:
        assert topic.type.count('/') == 2 and topic.qos and topic.units, topic


def test_no_node_spells_a_topic_name():
    """Topic names live in tank_msgs_py.contract only (the house rule)."""
    pattern = re.compile(r"""['"]/(tank_line|clock)[/'"]""")
    offenders = []
    for path in (ROOT / 'src').rglob('*.py'):
        if path.name == 'contract.py' or 'ros2_lite' in path.parts:
            continue
        offenders += [f'{path}:{n}' for n, line in enumerate(path.read_text().splitlines(), 1)
                      if pattern.search(line)]
    assert not offenders, f'topic names spelled outside the contract: {offenders}'


def test_station_tank_inverts_station_name():
    for tank in (1, 9, 50):
        assert contract.station_tank(contract.station_name(tank)) == tank
    for name in ('src_tank_0', 'src_tank_', 'src_tank_2_standby', 'src_tank_x', 'plant'):
        assert contract.station_tank(name) is None, name


def test_command_log_and_fallback_pack_what_their_readers_unpack():
    import json
    from tank_msgs_py import command_codec
    entry = json.loads(command_codec.pack_command_log(contract.CMD_ALARM, 1, 'ack all', None))
    assert entry == {'topic': contract.CMD_ALARM, 'accepted': True, 'text': 'ack all',
                     'last_t_s': None}
    announced = command_codec.unpack_json(
        command_codec.pack_fallback(60, contract.Structure.SRC_TRACKING, 'MPC lost'),
        contract.FALLBACK, command_codec.FALLBACK_KEYS)
    assert announced == {'t_s': 60.0, 'structure': 'src_tracking', 'reason': 'MPC lost'}
    assert command_codec.fallback_text('MPC lost', 'src_tracking') == \
        'MPC lost: switching to src_tracking'
