"""``ros2 run <package> <executable> [args...]`` (ros2run).

The executable replaces this process (``os.execve``) instead of running as a child: the PID the
caller holds is the node's, so SIGTERM / SIGINT sent to it reach the node directly and its exit
code is the command's, with nothing in between to forward signals.
"""
import argparse
import os
import shlex

from ..api import ament
from . import CommandError


def add_arguments(parser):
    """Add ros2run's arguments: package, executable, then everything else passed through."""
    parser.add_argument('package_name', help='Name of the ROS package')
    parser.add_argument('executable_name', help='Name of the executable')
    parser.add_argument(
        '--prefix', metavar='PREFIX',
        help='Prefix command, which should go before the executable. Command must be wrapped '
             'in quotes if it contains spaces (e.g. --prefix "gdb -ex run --args").')
    parser.add_argument(
        'argv', nargs=argparse.REMAINDER,
        help='Pass arbitrary arguments to the executable (including --ros-args ...)')
    parser.set_defaults(main=main, help_parser=parser)


def main(args) -> int:
    """Resolve the executable in the ament index and exec it; return only on failure."""
    try:
        path = ament.resolve_executable(args.package_name, args.executable_name)
    except LookupError as error:
        raise CommandError(str(error)) from None
    cmd = ament.command_for(path) + list(args.argv)
    if args.prefix:
        cmd = shlex.split(args.prefix) + cmd
    env = ament.with_ament_prefix_path(os.environ)
    try:
        os.execvpe(cmd[0], cmd, env)
    except OSError as error:
        raise CommandError(f"Failed to run '{' '.join(cmd)}': {error.strerror}") from None
