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
