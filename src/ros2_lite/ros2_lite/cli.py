"""The ``ros2`` command: ros2cli's syntax for run, topic, node, param, interface and bag.

Only the module of the command given is imported, so that ``ros2 run`` does not load rclpy or
rosbags before it execs the node. Errors are printed as one line on stderr with exit code 1,
never as a traceback.
"""
import argparse
import importlib
import os
import sys

COMMANDS = {
    'bag': ('ros2_lite.verb.bag', 'Various rosbag related sub-commands'),
    'interface': ('ros2_lite.verb.interface', 'Show information about ROS interfaces'),
    'node': ('ros2_lite.verb.node', 'Various node related sub-commands'),
    'param': ('ros2_lite.verb.param', 'Various param related sub-commands'),
    'run': ('ros2_lite.verb.run', 'Run a package specific executable'),
    'topic': ('ros2_lite.verb.topic', 'Various topic related sub-commands'),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Return the ``ros2`` parser, with the arguments of ``command`` (if any) filled in."""
    parser = argparse.ArgumentParser(
        prog='ros2', description='ros2 is an extensible command-line tool for ROS 2 '
                                 '(ros2_lite: run, topic, node, param, interface and bag on '
                                 'top of rclpy).')
    parser.set_defaults(main=None, help_parser=parser)
    commands = parser.add_subparsers(
        title='Commands', metavar='Call `ros2 <command> -h` for more detailed usage.')
    for name, (module_name, help_text) in COMMANDS.items():
        command_parser = commands.add_parser(name, help=help_text, description=help_text)
        command_parser.set_defaults(main=None, help_parser=command_parser)
        if name == command:
            importlib.import_module(module_name).add_arguments(command_parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``ros2 <command> ...``; return the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((arg for arg in argv if not arg.startswith('-')), None)
    try:
        args = build_parser(command).parse_args(argv)
        if args.main is None:
            args.help_parser.print_help()
            return 0
        code = args.main(args)
    except (ValueError, LookupError, RuntimeError) as error:
        # CommandError and the api's ValueError / LookupError carry a one-line explanation.
        print(str(error) or type(error).__name__, file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
    except BrokenPipeError:
        # The reader went away (`ros2 topic echo ... | head`): stop quietly, as shell tools do
        # (stdout to /dev/null, so the interpreter's final flush does not fail again).
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    return code or 0


if __name__ == '__main__':
    sys.exit(main())
