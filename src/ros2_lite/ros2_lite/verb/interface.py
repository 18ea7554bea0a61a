"""``ros2 interface show`` (ros2interface), for the message types installed in the venv."""
import sys

from ..api.interfaces import interface_lines
from . import add_verb
from . import add_verbs
from . import CommandError


def add_arguments(parser):
    """Add the interface verbs."""
    verbs = add_verbs(parser, 'Verbs')
    sub = add_verb(verbs, 'show', show_main, 'Output the interface definition')
    comments = sub.add_mutually_exclusive_group()
    comments.add_argument('--all-comments', action='store_true',
                          help='Show all comments, including for nested interface definitions')
    comments.add_argument('--no-comments', action='store_true',
                          help='Show no comments or whitespace')
    sub.add_argument('type', help="Show an interface definition (e.g. "
                                  "'example_interfaces/msg/String'). Passing '-' reads the "
                                  "argument from stdin (e.g. 'ros2 topic type /chatter | ros2 "
                                  "interface show -').")


def show_main(args) -> int:
    """Print the .msg definition, nested types indented (ros2cli's format)."""
    type_name = args.type
    if type_name == '-':
        type_name = sys.stdin.readline().strip()
        if not type_name:
            raise CommandError('the passed value is empty')
    if len(type_name.split('/')) != 3:
        raise CommandError(f"Invalid name '{type_name}'. Expected three parts separated by '/'")
    for line in interface_lines(type_name, not args.no_comments, args.all_comments):
        print(line)
    return 0
