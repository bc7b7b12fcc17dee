"""`ros2 interface show | list | package | packages`.

`show` prints the definition file as written; after each field whose type is a message, that
message's definition follows, one tab deeper per level. Like the real Jazzy tool, nested
definitions drop comment lines, blank lines and trailing comments unless --all-comments is given
(the text is cut where the comment text starts, so a trailing '#' stays, as in ros2interface),
and --no-comments does the same for the top level. Lines are classified with
rosidl_adapter.parser (what ros2interface uses) when it is importable, otherwise with an
equivalent built-in classifier.
"""

from __future__ import annotations

import re
import sys
from typing import Iterator, Optional

from . import Verb, add_verbs, dispatch

DESCRIPTION = 'Show information about ROS interfaces'

SEPARATORS = ('---',)
_PRIMITIVES = {
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring', 'time', 'duration'}


class _Line:
    """One line of a definition file: raw text, comment / trailing comment, nested type."""

    __slots__ = ('text', 'is_comment', 'trailing_comment', 'nested_type')

    def __init__(self, text: str):
        self.text = text
        self.is_comment = False
        self.trailing_comment: Optional[str] = None
        self.nested_type: Optional[str] = None


def _classify_with_adapter(parser_module, pkg: str, name: str, text: str) -> _Line:
    line = _Line(text)
    if text in SEPARATORS:
        return line
    spec = parser_module.parse_message_string(pkg_name=pkg, msg_name=name, message_string=text)
    line.is_comment = bool(spec.annotations.get('comment'))
    element = spec.fields[0] if spec.fields else (spec.constants[0] if spec.constants else None)
    if element is not None and element.annotations.get('comment'):
        line.trailing_comment = element.annotations['comment'][0]
    if spec.fields:
        field_type = spec.fields[0].type
        type_str = str(field_type)
        if '/' in type_str:
            if field_type.is_array:
                type_str = type_str[:type_str.find('[')]
            line.nested_type = type_str.replace('/', '/msg/')
    return line


def _classify_builtin(pkg: str, name: str, text: str) -> _Line:
    """Same classification as rosidl_adapter for the common cases, without it."""
    line = _Line(text)
    if text in SEPARATORS or not text.strip():
        return line
    if text.startswith('#'):
        line.is_comment = bool(text.lstrip('#').strip())
        return line
    if text[0].isspace():
        return line  # indented comment: ignored by the parser, printed as is
    body, sep, comment = text.partition('#')
    comment = comment.strip()
    if sep and comment:
        line.trailing_comment = comment
    tokens = body.split()
    if len(tokens) < 2 or '=' in body:
        return line  # constant (or unparsable): no nested type
    base = re.split(r'[\[<]', tokens[0], maxsplit=1)[0]
    if base in _PRIMITIVES:
        return line
    if '/' in base:
        type_pkg, type_name = base.split('/', 1)
    elif base == 'Header':
        type_pkg, type_name = 'std_msgs', 'Header'
    else:
        type_pkg, type_name = pkg, base
    line.nested_type = f'{type_pkg}/msg/{type_name}'
    return line


def _interface_lines(identifier: str) -> Iterator[_Line]:
    from ..interfaces import get_interface_path
    parts = identifier.split('/')
    if len(parts) != 3:
        raise ValueError(
            f"Invalid name '{identifier}'. Expected three parts separated by '/'")
    pkg, _, name = parts
    path = get_interface_path(identifier)
    try:
        import rosidl_adapter.parser as adapter
    except ImportError:
        adapter = None
    with open(path) as f:
        for raw in f:
            text = raw.rstrip()
            if adapter is not None:
                try:
                    yield _classify_with_adapter(adapter, pkg, name, text)
                    continue
                except Exception:
                    pass
            yield _classify_builtin(pkg, name, text)


def _print_line(line: _Line, show_comments: bool, indent: int) -> None:
    text = line.text
    if not show_comments:
        if not text or line.is_comment:
            return
        if line.trailing_comment is not None:
            start = text.find(line.trailing_comment)
            if start > 0:
                text = text[:start - 1].strip()
    if text:
        print('\t' * indent + text)
    else:
        print()


def show_interface(identifier: str, show_comments: bool = True,
                   show_nested_comments: bool = False, indent: int = 0) -> None:
    for line in _interface_lines(identifier):
        _print_line(line, show_comments, indent)
        if line.nested_type:
            show_interface(line.nested_type, show_comments=show_nested_comments,
                           show_nested_comments=show_nested_comments, indent=indent + 1)


def _show_args(parser):
    group = parser.add_mutually_exclusive_group()
    group.add_argument('--all-comments', action='store_true', default=False,
                       help='Show all comments, including for nested interface definitions')
    group.add_argument('--no-comments', action='store_true', default=False,
                       help='Show no comments or whitespace')
    parser.add_argument(
        'type',
        help="Show an interface definition (e.g. 'example_interfaces/msg/String'). Passing '-' "
             "reads the argument from stdin (e.g. 'ros2 topic type /chatter | ros2 interface "
             "show -').")


def _show(args):
    from ..interfaces import normalize_identifier
    identifier = args.type
    if identifier == '-':
        if sys.stdin.isatty():
            return 'expected stdin pipe'
        identifier = sys.stdin.readline().strip()
    if not identifier:
        return 'the passed value is empty'
    try:
        identifier = normalize_identifier(identifier)  # accept 'pkg/Type' as well
        show_interface(identifier, show_comments=args.all_comments or not args.no_comments,
                       show_nested_comments=args.all_comments)
    except (ValueError, LookupError) as e:
        return str(e)


def _kind_flags(parser, actions=True):
    parser.add_argument('-m', '--only-msgs', action='store_true',
                        help='Print out only the message types')
    parser.add_argument('-s', '--only-srvs', action='store_true',
                        help='Print out only the service types')
    if actions:
        parser.add_argument('-a', '--only-actions', action='store_true',
                            help='Print out only the action types')


def _list(args):
    from .. import interfaces as itf
    sections = [('Messages:', itf.get_message_interfaces, args.only_msgs),
                ('Services:', itf.get_service_interfaces, args.only_srvs),
                ('Actions:', itf.get_action_interfaces, args.only_actions)]
    any_selected = args.only_msgs or args.only_srvs or args.only_actions
    for title, getter, selected in sections:
        if any_selected and not selected:
            continue
        print(title)
        found = getter()
        for pkg in sorted(found):
            for name in sorted(found[pkg]):
                print(f'    {pkg}/{name}')


def _package_args(parser):
    _kind_flags(parser)
    parser.add_argument('package_name', help="Name of the ROS package (e.g. 'example_interfaces')")


def _package(args):
    from ..interfaces import get_interfaces
    hidden = []
    if args.only_msgs or args.only_srvs or args.only_actions:
        hidden = [k for k, on in (('msg', args.only_msgs), ('srv', args.only_srvs),
                                  ('action', args.only_actions)) if not on]
    try:
        found = get_interfaces([args.package_name])
    except LookupError as e:
        return str(e)
    for pkg in sorted(found):
        for name in found[pkg]:
            if name.split('/', 1)[0] in hidden:
                continue
            print(f'{pkg}/{name}')


def _packages(args):
    from .. import interfaces as itf
    if args.only_msgs:
        names = itf.get_message_interfaces().keys()
    elif args.only_srvs:
        names = itf.get_service_interfaces().keys()
    elif args.only_actions:
        names = itf.get_action_interfaces().keys()
    else:
        names = itf.get_interfaces().keys()
    for name in sorted(names):
        print(name)


VERBS = [
    Verb('list', 'List all interface types available', _kind_flags, _list),
    Verb('package', 'Output a list of available interface types within one package',
         _package_args, _package),
    Verb('packages', 'Output a list of packages that provide interfaces', _kind_flags, _packages),
    Verb('show', 'Output the interface definition', _show_args, _show),
]


def add_arguments(parser, cli_name):
    add_verbs(parser, cli_name, VERBS)


def main(*, parser, args):
    return dispatch(args)
