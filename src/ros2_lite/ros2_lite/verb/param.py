"""``ros2 param list | get | set | describe | dump | load`` (ros2param), ros2cli's texts."""
import re
import sys

from rclpy.parameter import get_parameter_value
from rclpy.parameter import parameter_dict_from_yaml_file

from ..api import param as api
from ..api.graph import fully_qualified_node_names
from . import add_node_arguments
from . import add_verb
from . import add_verbs
from . import cli_node
from . import CommandError
from . import DEFAULT_SPIN_TIME
from . import DEFAULT_TOPIC_WAIT
from . import settle
from . import wait_for_node


def _node_verb(verbs, name, main, help_text, node_help='Name of the ROS node'):
    sub = add_verb(verbs, name, main, help_text)
    add_node_arguments(sub)
    sub.add_argument('target', metavar='node_name', help=node_help)
    sub.add_argument('--include-hidden-nodes', action='store_true',
                     help='Consider hidden nodes as well')
    sub.add_argument('--timeout', metavar='N', type=float, default=DEFAULT_TOPIC_WAIT,
                     help='Wait for N seconds until node becomes available (default '
                          f'{DEFAULT_TOPIC_WAIT:g} sec: discovery here takes up to the '
                          'announcement period and 1.2 s, api.graph.discovery_min_s)')
    return sub


def add_arguments(parser):
    """Add the param verbs."""
    verbs = add_verbs(parser, 'Verbs')

    sub = add_verb(verbs, 'list', list_main, 'Output a list of available parameters')
    add_node_arguments(sub, spin_time=DEFAULT_SPIN_TIME)
    sub.add_argument('target', metavar='node_name', nargs='?', help='Name of the ROS node')
    sub.add_argument('--filter', nargs=1, help='Only parameters matching the regex expression '
                                               'will be showed. Supports `re` regex syntax.')
    sub.add_argument('--include-hidden-nodes', action='store_true',
                     help='Consider hidden nodes as well')
    sub.add_argument('--param-prefixes', nargs='+', default=[],
                     help='Only list parameters with the provided prefixes')
    sub.add_argument('--param-type', action='store_true',
                     help='Print parameter types with parameter names')

    sub = _node_verb(verbs, 'get', get_main, 'Get parameter')
    sub.add_argument('parameter_name', help='Name of the parameter')
    sub.add_argument('--hide-type', action='store_true', help='Hide the type information')

    sub = _node_verb(verbs, 'set', set_main, 'Set parameter')
    sub.add_argument('parameter_name', help='Name of the parameter')
    sub.add_argument('value', help='Value of the parameter')

    sub = _node_verb(verbs, 'describe', describe_main,
                     'Show descriptive information about declared parameters')
    sub.add_argument('parameter_names', nargs='+', help='Names of the parameters')

    _node_verb(verbs, 'dump', dump_main,
               'Show all of the parameters of a node in a YAML file format')

    sub = _node_verb(verbs, 'load', load_main, 'Load parameter file for a node')
    sub.add_argument('parameter_file', help='Parameter file')
    sub.add_argument('--no-use-wildcard', action='store_true',
                     help="Do not load parameters in the '/**' namespace into the node")


def list_main(args) -> int:
    """Print the parameter names of one node, or of every node under its name."""
    regex = re.compile(args.filter[0]) if args.filter else None
    with cli_node(args) as node:
        nodes = fully_qualified_node_names(settle(node, args.spin_time)[0],
                                           args.include_hidden_nodes)
        if args.target:
            wanted = api.absolute_node_name(args.target)
            if wanted not in nodes:
                raise CommandError('Node not found')
            nodes = [wanted]
        for name in nodes:
            try:
                calls = api.ParameterCalls(node, name)
                names = calls.list(args.param_prefixes)
            except RuntimeError as error:
                print(error, file=sys.stderr)
                continue
            if regex is not None:
                names = [n for n in names if regex.match(n)]
            if not args.target and names:
                print(f'{name}:')
            types = {}
            if args.param_type and names:
                types = {d.name: api.TYPE_NAMES[d.type] for d in calls.describe(names)}
            for n in names:
                print(f'  {n} (type: {types[n]})' if args.param_type else f'  {n}')
    return 0


def _calls(node, args) -> 'api.ParameterCalls':
    name = api.absolute_node_name(args.target)
    if not wait_for_node(node, name, args.include_hidden_nodes, args.timeout):
        raise CommandError('Node not found')
    return api.ParameterCalls(node, name)


def get_main(args) -> int:
    """Print one parameter's value with ros2cli's type label."""
    with cli_node(args) as node:
        values = _calls(node, args).get([args.parameter_name])
        if not values:
            raise CommandError('Parameter not set')
        print(api.format_get(values[0], args.hide_type))
    return 0


def set_main(args) -> int:
    """Set one parameter from a YAML value; print ros2cli's result line.

    Unlike ros2cli (exit code 0 either way), a refused set exits with code 1, so that a
    script can tell; the reason is on stderr as ros2cli prints it.
    """
    from rcl_interfaces.msg import Parameter
    with cli_node(args) as node:
        parameter = Parameter(name=args.parameter_name,
                              value=get_parameter_value(string_value=args.value))
        result = _calls(node, args).set([parameter])[0]
        print(api.result_line(result), file=sys.stdout if result.successful else sys.stderr)
    return 0 if result.successful else 1


def describe_main(args) -> int:
    """Print the descriptor of each parameter named."""
    with cli_node(args) as node:
        for descriptor in _calls(node, args).describe(args.parameter_names):
            print(api.format_descriptor(descriptor))
    return 0


def dump_main(args) -> int:
    """Print every parameter of the node as a parameter file (YAML)."""
    with cli_node(args) as node:
        calls = _calls(node, args)
        names = calls.list()
        values = [api.python_value(v) for v in calls.get(names)] if names else []
        print(api.dump_yaml(calls.node_name, names, values))
    return 0


def _file_parameters(path: str, node_name: str, use_wildcard: bool) -> list:
    """The parameters of ``path`` for ``node_name``: its section, after '/**' if wanted."""
    import yaml
    try:
        with open(path, encoding='utf-8') as f:
            keys = set((yaml.safe_load(f) or {}).keys())
        sections = [key for key in (node_name, node_name.lstrip('/')) if key in keys]
        if not sections and not (use_wildcard and '/**' in keys):
            raise RuntimeError(f'Param file does not contain parameters for {node_name}, only '
                               f'for nodes: {sorted(keys)}')
        parameters = {}
        if use_wildcard and '/**' in keys:
            parameters.update(parameter_dict_from_yaml_file(path, True, ['/**']))
        for key in sections:
            parameters.update(parameter_dict_from_yaml_file(path, False, [key]))
        return list(parameters.values())
    except (OSError, RuntimeError, AttributeError, yaml.YAMLError) as error:
        raise CommandError(f"Cannot load parameter file '{path}': "
                           + ' '.join(str(error).split())) from None


def load_main(args) -> int:
    """Set the parameters of a parameter file on the node, one by one, as ros2cli does.

    Only the node's own section (and '/**' unless ``--no-use-wildcard``) is loaded, not the
    sections of other nodes in the same file.
    """
    node_name = api.absolute_node_name(args.target)
    parameters = _file_parameters(args.parameter_file, node_name, not args.no_use_wildcard)
    failed = False
    with cli_node(args) as node:
        results = _calls(node, args).set(parameters) if parameters else []
        for parameter, result in zip(parameters, results):
            failed |= not result.successful
            print(api.result_line(result, parameter.name),
                  file=sys.stdout if result.successful else sys.stderr)
    return 1 if failed else 0
