"""``ros2 node list | info`` (ros2node), on the settled graph (api.graph.settled_graph)."""
import sys

from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

from ..api.graph import fully_qualified_node_names
from . import add_node_arguments
from . import add_verb
from . import add_verbs
from . import cli_node
from . import CommandError
from . import DEFAULT_SPIN_TIME
from . import settle


def add_arguments(parser):
    """Add the node verbs."""
    verbs = add_verbs(parser, 'Verbs')
    sub = add_verb(verbs, 'list', list_main, 'Output a list of available nodes')
    add_node_arguments(sub, spin_time=DEFAULT_SPIN_TIME)
    sub.add_argument('-a', '--all', action='store_true',
                     help='Display all nodes even hidden ones')
    sub.add_argument('-c', '--count-nodes', action='store_true',
                     help='Only display the number of nodes discovered')

    sub = add_verb(verbs, 'info', info_main, 'Output information about a node')
    add_node_arguments(sub, spin_time=DEFAULT_SPIN_TIME)
    sub.add_argument('target', metavar='node_name', help='Node name to request information')
    sub.add_argument('--include-hidden', action='store_true',
                     help='Display hidden topics, services, and actions as well')


def list_main(args) -> int:
    """Print the fully qualified names of the nodes in the graph."""
    with cli_node(args) as node:
        names = fully_qualified_node_names(settle(node, args.spin_time)[0], args.all)
        if args.count_nodes:
            print(len(names))
            return 0
        if len(set(names)) != len(names):
            print('WARNING: Be aware that there are nodes in the graph that share an exact '
                  'name, which can have unintended side effects.', file=sys.stderr)
        for name in names:
            print(name)
    return 0


def _split_node_name(full_name: str) -> tuple[str, str]:
    """``/ns/name`` -> ``('name', '/ns')`` (ros2node's parse_node_name)."""
    full_name = full_name if full_name.startswith('/') else '/' + full_name
    namespace, _, name = full_name.rpartition('/')
    return name, namespace or '/'


def node_info_sections(node, full_name: str, include_hidden: bool):
    """``[(title, [(name, types)])]`` of ``ros2 node info``, in ros2cli's order."""
    from rclpy.action.graph import get_action_client_names_and_types_by_node
    from rclpy.action.graph import get_action_server_names_and_types_by_node
    name, namespace = _split_node_name(full_name)
    queries = [
        ('Subscribers', node.get_subscriber_names_and_types_by_node),
        ('Publishers', node.get_publisher_names_and_types_by_node),
        ('Service Servers', node.get_service_names_and_types_by_node),
        ('Service Clients', node.get_client_names_and_types_by_node),
        ('Action Servers', lambda n, ns: get_action_server_names_and_types_by_node(node, n, ns)),
        ('Action Clients', lambda n, ns: get_action_client_names_and_types_by_node(node, n, ns)),
    ]
    return [(title, [(topic, types) for topic, types in query(name, namespace)
                     if include_hidden or not topic_or_service_is_hidden(topic)])
            for title, query in queries]


def info_main(args) -> int:
    """Print a node's subscribers, publishers, services and actions (ros2cli's layout)."""
    with cli_node(args) as node:
        full_name = args.target
        names = fully_qualified_node_names(settle(node, args.spin_time)[0],
                                           args.include_hidden)
        count = names.count(full_name)
        if count > 1:
            print(f'There are {count} nodes in the graph with the exact name "{full_name}". '
                  'You are seeing information about only one of them.', file=sys.stderr)
        if not count:
            raise CommandError(f"Unable to find node '{full_name}'")
        print(full_name)
        for title, entries in node_info_sections(node, full_name, args.include_hidden):
            print(f'  {title}:')
            # ros2cli prints the entries joined by newlines: an empty section is a blank line.
            print(*[f'    {topic}: {", ".join(types)}' for topic, types in entries], sep='\n')
    return 0
