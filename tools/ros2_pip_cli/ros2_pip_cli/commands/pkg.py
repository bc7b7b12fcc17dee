"""`ros2 pkg list | prefix <pkg> | executables [<pkg>]`."""

from __future__ import annotations

import os

from . import Verb, add_verbs, dispatch

DESCRIPTION = 'Various package related sub-commands'


def _list_args(parser):
    pass


def _list(args):
    from ..ament import get_package_names
    for name in sorted(get_package_names()):
        print(name)


def _prefix_args(parser):
    parser.add_argument('package_name', help='The package name')
    parser.add_argument('--share', action='store_true',
                        help='Show share directory for the package')


def _prefix(args):
    from ..ament import get_prefix_path
    prefix_path = get_prefix_path(args.package_name)
    if prefix_path is None:
        return 'Package not found'
    if args.share:
        print(os.path.join(prefix_path, 'share', args.package_name))
    else:
        print(prefix_path)


def _executables_args(parser):
    parser.add_argument('package_name', nargs='?', help='The package name')
    parser.add_argument('--full-path', action='store_true', default=False,
                        help='Show full path of each executable')


def _executables(args):
    from ..ament import PackageNotFound, get_executable_paths, get_package_names
    names = [args.package_name] if args.package_name is not None else get_package_names()
    for package_name in sorted(names):
        try:
            paths = get_executable_paths(package_name=package_name)
        except PackageNotFound:
            raise RuntimeError(f"Package '{package_name}' not found") from None
        for path in sorted(paths):
            if args.full_path:
                print(path)
            else:
                print(package_name, os.path.basename(path))


VERBS = [
    Verb('executables', 'Output a list of package specific executables', _executables_args,
         _executables),
    Verb('list', 'Output a list of available packages', _list_args, _list),
    Verb('prefix', 'Output the prefix path of a package', _prefix_args, _prefix),
]


def add_arguments(parser, cli_name):
    add_verbs(parser, cli_name, VERBS)


def main(*, parser, args):
    return dispatch(args)
