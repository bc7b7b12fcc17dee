"""`ros2` for pip-only ROS 2 Jazzy installs (ros2cli is not on PyPI).

Implements the commonly used part of the real ros2cli with the same argument names, output
formats, error messages and exit codes: `ros2 run`, `ros2 pkg`, `ros2 topic`, `ros2 node`,
`ros2 interface`, `ros2 bag` (MCAP; its bag code lives in the workspace's regolith_bringup).
Each command group is one module in ros2_pip_cli.commands, registered in COMMANDS below; a
module provides DESCRIPTION, add_arguments(parser, cli_name) and main(*, parser, args). A
verb's main returns None/0 for success, an int exit code, or a string (printed to stderr, exit
code 1), like ros2cli; Ctrl-C (SIGINT) exits quietly with code 2
(signal.SIGINT), as ros2cli does, and SIGTERM quietly with code 143.

Stepping aside: when the real ros2cli is importable (a native ROS install, or ros2cli on
PYTHONPATH), main() hands over to it (`ros2cli.cli.main`), so the same command line runs the
real tool. Set the environment variable ROS2_PIP_CLI_FORCE=1 to always use this implementation.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import signal
import sys
from typing import List, Optional

FORCE_ENV = 'ROS2_PIP_CLI_FORCE'

# command name -> (module, one-line description shown by `ros2 --help`)
COMMANDS = {
    'bag': ('ros2_pip_cli.commands.bag', 'Various rosbag related sub-commands'),
    'interface': ('ros2_pip_cli.commands.interface', 'Show information about ROS interfaces'),
    'node': ('ros2_pip_cli.commands.node', 'Various node related sub-commands'),
    'pkg': ('ros2_pip_cli.commands.pkg', 'Various package related sub-commands'),
    'run': ('ros2_pip_cli.commands.run', 'Run a package specific executable'),
    'topic': ('ros2_pip_cli.commands.topic', 'Various topic related sub-commands'),
}


def _real_ros2cli_available() -> bool:
    if os.environ.get(FORCE_ENV, '') not in ('', '0'):
        return False
    try:
        spec = importlib.util.find_spec('ros2cli')
    except (ImportError, ValueError):
        return False
    if spec is None:
        return False
    ours = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    locations = list(spec.submodule_search_locations or []) + ([spec.origin] if spec.origin else [])
    for loc in locations:
        loc = os.path.abspath(loc)
        if loc == ours or loc.startswith(ours + os.sep):
            return False
    return True


def _hand_over_to_ros2cli():
    try:
        from ros2cli.cli import main as ros2cli_main
    except ImportError as e:  # a broken or partial ros2cli: fall back to this implementation
        print(f'ros2_pip_cli: found ros2cli but could not import it ({e}); using '
              'ros2_pip_cli', file=sys.stderr)
        return
    sys.exit(ros2cli_main())


def _selected_command(argv: List[str]) -> Optional[str]:
    for arg in argv:
        if arg.startswith('-'):
            continue
        return arg if arg in COMMANDS else None
    return None


def build_parser(argv: List[str], script_name: str = 'ros2'):
    parser = argparse.ArgumentParser(
        prog=script_name,
        description=f'{script_name} is an extensible command-line tool for ROS 2.',
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        '--use-python-default-buffering', action='store_true', default=False,
        help='Do not force line buffering in stdout and instead use the python default '
             'buffering, which might be affected by PYTHONUNBUFFERED/-u and depends on '
             'whatever stdout is interactive or not')
    subparsers = parser.add_subparsers(
        title='Commands', dest='_command',
        metavar=f'Call `{script_name} <command> -h` for more detailed usage.')
    selected = _selected_command(argv)
    modules = {}
    for name in sorted(COMMANDS):
        module_name, description = COMMANDS[name]
        sub = subparsers.add_parser(
            name, help=description, description=description,
            formatter_class=argparse.RawDescriptionHelpFormatter)
        if name == selected:
            module = importlib.import_module(module_name)
            module.add_arguments(sub, f'{script_name} {name}')
            modules[name] = module
    return parser, modules


def _run(argv: List[str]):
    parser, modules = build_parser(argv)
    args = parser.parse_args(argv)
    if not args.use_python_default_buffering:
        try:
            sys.stdout.reconfigure(line_buffering=True)
        except (AttributeError, ValueError):
            pass
    if args._command is None:
        parser.print_help()
        return 0
    return modules[args._command].main(parser=parser, args=args)


_signal_rc = None  # exit code of a SIGINT / SIGTERM received, None if none was


def _on_signal(signum, frame):
    # rclpy's own handlers (installed by rclpy.init) shut the context down and then chain to
    # this one; remembering the signal lets main() report any error that follows from the
    # shutdown (e.g. "context is invalid", ExternalShutdownException) as the interruption it is.
    global _signal_rc
    _signal_rc = signal.SIGINT if signum == signal.SIGINT else 128 + signum
    raise KeyboardInterrupt


def main(argv: Optional[List[str]] = None) -> int:
    if _real_ros2cli_available():
        _hand_over_to_ros2cli()
    argv = sys.argv[1:] if argv is None else list(argv)
    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    try:
        try:
            rc = _run(argv)
        except BaseException:
            if _signal_rc is not None:
                raise KeyboardInterrupt from None
            raise
        if _signal_rc is not None:
            rc = _signal_rc
    except KeyboardInterrupt:
        rc = _signal_rc if _signal_rc is not None else signal.SIGINT
    except RuntimeError as e:
        rc = str(e)
    except BrokenPipeError:  # e.g. `ros2 pkg list | head`
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    if rc is None:
        return 0
    if isinstance(rc, str):
        print(rc, file=sys.stderr)
        return 1
    return int(rc)


if __name__ == '__main__':
    sys.exit(main())
