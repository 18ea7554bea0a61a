"""``ros2 node list`` (ros2node)."""
import sys

from ..api.graph import fully_qualified_node_names
from . import add_node_arguments
from . import add_verb
from . import add_verbs
from . import cli_node
from . import DEFAULT_SPIN_TIME
from . import discover


def add_arguments(parser):
    """Add the node verbs."""
    verbs = add_verbs(parser, 'Verbs')
    sub = add_verb(verbs, 'list', list_main, 'Output a list of available nodes')
    add_node_arguments(sub, spin_time=DEFAULT_SPIN_TIME)
    sub.add_argument('-a', '--all', action='store_true',
                     help='Display all nodes even hidden ones')
    sub.add_argument('-c', '--count-nodes', action='store_true',
                     help='Only display the number of nodes discovered')


def list_main(args) -> int:
    """Print the fully qualified names of the nodes in the graph."""
    with cli_node(args) as node:
        discover(node, args.spin_time)
        names = fully_qualified_node_names(node.get_node_names_and_namespaces(), args.all)
        if args.count_nodes:
            print(len(names))
            return 0
        if len(set(names)) != len(names):
            print('WARNING: Be aware that there are nodes in the graph that share an exact '
                  'name, which can have unintended side effects.', file=sys.stderr)
        for name in names:
            print(name)
    return 0
