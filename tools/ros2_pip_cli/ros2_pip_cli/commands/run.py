"""`ros2 run [--prefix PREFIX] <package> <executable> [argv ...]`.

Resolution as in ros2run: the package prefix from the ament index, then the one executable file
named <executable> below <prefix>/lib/<package>. The executable replaces this process
(os.execvp), so signals such as SIGINT go straight to the node.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys

DESCRIPTION = 'Run a package specific executable'


def add_arguments(parser, cli_name):
    parser.add_argument(
        '--prefix',
        help='Prefix command, which should go before the executable. Command must be wrapped '
             "in quotes if it contains spaces (e.g. --prefix 'gdb -ex run --args').")
    parser.add_argument('package_name', help='Name of the ROS package')
    parser.add_argument('executable_name', help='Name of the executable')
    parser.add_argument('argv', nargs=argparse.REMAINDER,
                        help='Pass arbitrary arguments to the executable')


def main(*, parser, args):
    from ..ament import MultipleExecutables, PackageNotFound, get_executable_path
    try:
        path = get_executable_path(package_name=args.package_name,
                                   executable_name=args.executable_name)
    except PackageNotFound:
        raise RuntimeError(f"Package '{args.package_name}' not found") from None
    except MultipleExecutables as e:
        raise RuntimeError('Multiple executables found:' + ''.join(f'\n- {p}' for p in e.paths)) from e
    except EnvironmentError as e:  # AMENT_PREFIX_PATH not set
        raise RuntimeError(str(e)) from e
    if path is None:
        return 'No executable found'
    cmd = [path] + list(args.argv)
    if args.prefix is not None:
        cmd = shlex.split(args.prefix) + cmd
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        os.execvp(cmd[0], cmd)
    except OSError as e:
        return f"Failed to execute '{cmd[0]}': {e}"
