"""``sutton-rl``: one program for every command of the package.

Usage::

    sutton-rl <command> [args...]
    sutton-rl --help | --version | --list
    sutton-rl --dry-run <command> [args...]   # print what would run, run nothing:
                                              # target, argv and the package path

``SUTTON_RL_DRY_RUN=1`` in the environment does the same as ``--dry-run``
(handy through ``ros2 run sutton_rl <command>``, which cannot pass it).

Each command is a ``main(argv)`` function in some module, imported only when
the command runs, so ``sutton-rl --help`` is fast and works without ROS. The
target gets every argument after the command name unchanged (``--help`` and
``--ros-args ...`` included) as a list without the program name; ``sys.argv``
is set to ``['sutton-rl <command>', *args]`` for code that reads it (argparse's
``prog``, ``rclpy.init()`` with no ``args``). Its return value becomes the exit
status (an ``int`` as is, anything else -> 0; Ctrl-C -> 130).

On a ROS 2 install the same commands are the executables
``<prefix>/lib/sutton_rl/<command>`` (``ros2 run sutton_rl learner``), thin
scripts that call ``sutton-rl <command>``.
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import NamedTuple

from sutton_rl import __version__

#: Exit status for usage errors and for commands this install cannot run.
EXIT_USAGE = 2

PROG = 'sutton-rl'


class Command(NamedTuple):
    module: str
    function: str
    help: str


#: name -> where its ``main(argv)`` lives. Add new commands here.
COMMANDS: dict[str, Command] = {
    'demo': Command('sutton_rl.apps.demo', 'main',
                    'run the end-to-end demo'),
    'learner': Command('sutton_rl.ros.learner', 'main',
                       'ROS 2 node: tile-coding Sarsa(lambda) learner'),
    'plant': Command('sutton_rl.ros.plant', 'main',
                     'ROS 2 node: a control plant (mountain car, acrobot, puddle world)'),
    'experiment_manager': Command('sutton_rl.ros.experiment_manager', 'node_main',
                                  'ROS 2 node: run a sweep (--ros-args -p sweep:=FILE ...)'),
    'sweep': Command('sutton_rl.ros.experiment_manager', 'main',
                     'run a sweep of learning experiments (sweep FILE [options])'),
    'plant_host': Command('sutton_rl.ros.plant_host', 'plant_host_main',
                          'ROS 2 node: a plant the sweep manager can reseed between runs'),
    'adapter': Command('sutton_rl.ros.adapter', 'main',
                       "ROS 2 node: a robot's own topics as a contract plant (-p config_file:=FILE)"),
    'check-plant': Command('sutton_rl.ros.check_plant', 'main',
                           'check a plant on the graph against the topic contract (PASS/WARN/FAIL per rule)'),
    'check_plant': Command('sutton_rl.ros.check_plant', 'main',
                           'same as check-plant (the name of its ROS 2 executable)'),
    'record': Command('sutton_rl.ros.recorder', 'main',
                      'ROS 2 node: record topics and trials to MCAP (rosbag2 layout)'),
    'watch': Command('sutton_rl.ros.watch', 'main',
                     'ROS 2 node: serve pairs and a sweep live to Foxglove (needs pip install "sutton_rl[watch]")'),
    'analyze': Command('sutton_rl.apps.analyze', 'main',
                       'analyse recorded runs and plot learning curves'),
    'recover': Command('sutton_rl.apps.recover', 'main',
                       'rewrite an unclosed recording (a killed recorder) into a complete, indexed MCAP file'),
}


def usage() -> str:
    width = max(len(name) for name in COMMANDS)
    lines = [
        f'usage: {PROG} <command> [args...]',
        f'       {PROG} --help | --version | --list',
        f'       {PROG} --dry-run <command> [args...]',
        '',
        'Sutton (1996) sparse coarse coding: tile-coding Sarsa(lambda) on ROS 2.',
        '',
        'commands:',
    ]
    lines += [f'  {name:<{width}}  {cmd.help}' for name, cmd in COMMANDS.items()]
    lines += [
        '',
        f"'{PROG} <command> --help' shows a command's own options. Arguments after",
        'the command (including --ros-args ...) are passed to it unchanged.',
    ]
    return '\n'.join(lines)


def _error(message: str) -> int:
    print(f'{PROG}: {message}', file=sys.stderr)
    return EXIT_USAGE


def _is_module_or_parent(missing: str | None, module: str) -> bool:
    """True when ``missing`` (a ModuleNotFoundError's name) is ``module`` itself or a parent."""
    if not missing:
        return False
    return module == missing or module.startswith(missing + '.')


def resolve(name: str):
    """Import and return the ``main`` callable of command ``name``.

    Raises ``LookupError`` with a user-facing message when the command is
    unknown or not available in this version.
    """
    cmd = COMMANDS.get(name)
    if cmd is None:
        raise LookupError(f"unknown command '{name}' (see '{PROG} --help')")
    try:
        module = importlib.import_module(cmd.module)
    except ModuleNotFoundError as exc:
        if _is_module_or_parent(exc.name, cmd.module):
            raise LookupError(
                f"command '{name}' is not available in this version of sutton_rl "
                f'{__version__} (module {cmd.module} is not installed)') from None
        hint = ''
        if exc.name and exc.name.split('.')[0] in _ROS_MODULES:
            hint = ('; it needs ROS 2: source /opt/ros/jazzy/setup.bash, or '
                    'pip install -r requirements-ros.txt')
        raise LookupError(
            f"command '{name}' cannot run: Python module '{exc.name}' is not installed{hint}"
        ) from None
    func = getattr(module, cmd.function, None)
    if not callable(func):
        raise LookupError(
            f"command '{name}' is not available in this version of sutton_rl "
            f'{__version__} ({cmd.module} has no {cmd.function}())')
    return func


_ROS_MODULES = frozenset({
    'rclpy', 'std_msgs', 'std_srvs', 'sensor_msgs', 'ament_index_python',
    'builtin_interfaces', 'rcl_interfaces', 'rosidl_runtime_py', 'geometry_msgs', 'nav_msgs',
})


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    dry_run = os.environ.get('SUTTON_RL_DRY_RUN', '') not in ('', '0')
    if args and args[0] == '--dry-run':
        dry_run = True
        args = args[1:]
    if not args:
        print(usage(), file=sys.stderr)
        return EXIT_USAGE
    first = args[0]
    if first in ('-h', '--help', 'help') and not dry_run:
        if first == 'help' and len(args) > 1:
            # `sutton-rl help learner` == `sutton-rl learner --help`
            args = [args[1], '--help']
        else:
            print(usage())
            return 0
    elif first in ('-V', '--version') and not dry_run:
        print(f'{PROG} {__version__}')
        return 0
    elif first == '--list' and not dry_run:
        print('\n'.join(COMMANDS))
        return 0
    elif first.startswith('-'):
        return _error(f"unknown option '{first}' (see '{PROG} --help')")

    name, rest = args[0], args[1:]
    if dry_run:
        cmd = COMMANDS.get(name)
        if cmd is None:
            return _error(f"unknown command '{name}' (see '{PROG} --help')")
        print(f'target: {cmd.module}:{cmd.function}')
        print(f'argv: {rest!r}')
        print(f'package: {os.path.dirname(os.path.dirname(os.path.abspath(__file__)))}')
        return 0
    try:
        func = resolve(name)
    except LookupError as exc:
        return _error(str(exc))
    sys.argv = [f'{PROG} {name}', *rest]
    try:
        result = func(rest)
    except KeyboardInterrupt:
        return 130
    if isinstance(result, int):
        return result
    return 0


if __name__ == '__main__':
    sys.exit(main())
