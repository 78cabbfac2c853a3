"""Packaging promises of sutton_rl.

* ``colcon build`` (ROS 2 way) installs ``<prefix>/lib/sutton_rl/<exe>`` for
  ``ros2 run sutton_rl <exe>``, the ament marker, package.xml, config and
  launch files, and does not pollute the checkout.
* ``pip install`` gives the same ``lib/sutton_rl/<exe>`` and puts only
  ``sutton-rl`` on PATH (no generic ``learner``/``plant``/``demo``).
* ``sutton-rl`` lists its commands, and fails with exit 2 and a message (not
  a traceback) for unknown or not-yet-available commands.
"""

from __future__ import annotations

import ast
import glob
import importlib.metadata
import os
import shutil
import stat
import subprocess
import sys
import sysconfig
import time
import xml.etree.ElementTree as ET

import pytest

from sutton_rl import __version__
from sutton_rl.apps import cli

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PACKAGE = 'sutton_rl'
ROS_EXECUTABLES = ('learner', 'plant', 'plant_host', 'record', 'experiment_manager', 'demo', 'check_plant', 'watch')
BUILD_TIMEOUT = 300
PYVER = f'python{sys.version_info.major}.{sys.version_info.minor}'


# --------------------------------------------------------------------------- helpers

def run(cmd, *, env=None, cwd=None, timeout=60, check=True):
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)
    if check and proc.returncode != 0:
        pytest.fail(f'{cmd} exited {proc.returncode}\n--- stdout\n{proc.stdout[-4000:]}'
                    f'\n--- stderr\n{proc.stderr[-4000:]}')
    return proc


def checkout_litter() -> set[str]:
    """Build outputs a packaging tool may leave in the checkout."""
    names = {'build', 'install', 'log', 'dist'}
    found = {n for n in names if os.path.exists(os.path.join(REPO_ROOT, n))}
    found |= {os.path.basename(p) for p in glob.glob(os.path.join(REPO_ROOT, '*.egg-info'))}
    return found


def copy_checkout(dest: str) -> str:
    """Copy the source tree (tracked + untracked-not-ignored files) to ``dest``."""
    files = None
    if shutil.which('git') and os.path.isdir(os.path.join(REPO_ROOT, '.git')):
        proc = subprocess.run(['git', 'ls-files', '-z', '--cached', '--others', '--exclude-standard'],
                              cwd=REPO_ROOT, capture_output=True, timeout=60)
        if proc.returncode == 0:
            files = [f for f in proc.stdout.decode().split('\0') if f]
    if files is None:
        ignore = shutil.ignore_patterns('.git', '.venv', 'build', 'install', 'log', '*.egg-info',
                                        '__pycache__', '.pytest_cache', '.ruff_cache', 'out', 'runs')
        shutil.copytree(REPO_ROOT, dest, ignore=ignore, symlinks=True)
        return dest
    for rel in files:
        src = os.path.join(REPO_ROOT, rel)
        if not os.path.isfile(src):  # deleted but still tracked
            continue
        os.makedirs(os.path.dirname(os.path.join(dest, rel)), exist_ok=True)
        shutil.copy2(src, os.path.join(dest, rel))
    return dest


def ros2_run_lookup(package: str, executable: str) -> str | None:
    """What ``ros2 run`` does to find an executable (ros2pkg/ros2run api):
    ``<ament prefix of package>/lib/<package>/**/<executable>``, executable bit set."""
    from ament_index_python import get_package_prefix
    base = os.path.join(get_package_prefix(package), 'lib', package)
    found = []
    for dirpath, dirnames, filenames in os.walk(base):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith('.'))
        for name in sorted(filenames):
            path = os.path.join(dirpath, name)
            if name == executable and os.access(path, os.X_OK):
                found.append(path)
    assert len(found) <= 1, found
    return found[0] if found else None


def is_executable_file(path: str) -> bool:
    return os.path.isfile(path) and os.access(path, os.X_OK)


def dry_run_env(prefix_site: str, ament_prefix: str) -> dict:
    env = dict(os.environ)
    env['SUTTON_RL_DRY_RUN'] = '1'
    env['AMENT_PREFIX_PATH'] = ament_prefix + os.pathsep + env.get('AMENT_PREFIX_PATH', '')
    env['PYTHONPATH'] = prefix_site + os.pathsep + env.get('PYTHONPATH', '')
    return env


def parse_dry_run(stdout: str) -> dict:
    out = {}
    for line in stdout.splitlines():
        key, sep, value = line.partition(': ')
        if sep:
            out[key] = value
    return out


def setup_py_install_requires() -> list[str]:
    with open(os.path.join(REPO_ROOT, 'setup.py'), encoding='utf-8') as f:
        tree = ast.parse(f.read())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == 'install_requires':
            return [ast.literal_eval(e) for e in node.value.elts]
    raise AssertionError('setup.py has no install_requires')


def requirement_lines(name: str) -> list[str]:
    with open(os.path.join(REPO_ROOT, name), encoding='utf-8') as f:
        lines = [line.split('#', 1)[0].strip() for line in f]
    return [line for line in lines if line]


# --------------------------------------------------------------------------- static files

def test_package_xml():
    root = ET.parse(os.path.join(REPO_ROOT, 'package.xml')).getroot()
    assert root.tag == 'package' and root.get('format') == '3'
    assert root.findtext('name') == PACKAGE
    assert root.findtext('version') == __version__
    assert root.findtext('export/build_type') == 'ament_python'
    assert 'ament_python' in [e.text for e in root.findall('buildtool_depend')]
    exec_deps = {e.text for e in root.findall('exec_depend')}
    for dep in ('rclpy', 'std_msgs', 'std_srvs', 'sensor_msgs', 'ament_index_python',
                'python3-numpy', 'python3-yaml', 'python3-matplotlib'):
        assert dep in exec_deps
    assert 'python3-pytest' in {e.text for e in root.findall('test_depend')}


def test_ament_marker_and_setup_cfg():
    marker = os.path.join(REPO_ROOT, 'resource', PACKAGE)
    assert os.path.isfile(marker)
    with open(os.path.join(REPO_ROOT, 'setup.cfg'), encoding='utf-8') as f:
        cfg = f.read()
    assert 'script_dir=$base/lib/sutton_rl' in cfg.replace(' ', '')
    assert 'install_scripts=$base/lib/sutton_rl' in cfg.replace(' ', '')


def test_requirements_agree_and_keep_ros_wheels_out():
    install_requires = setup_py_install_requires()
    assert sorted(requirement_lines('requirements.txt')) == sorted(install_requires)
    # PyPI ROS wheels would fight an apt ROS install: never a hard dependency.
    for req in install_requires:
        name = req.split('>')[0].split('=')[0].split('<')[0].split('[')[0].strip().lower()
        assert not name.startswith('ros-') and name not in {
            'rclpy', 'std-msgs', 'std_msgs', 'ament-index-python', 'ament_index_python'}, req
    ros_reqs = requirement_lines('requirements-ros.txt')
    assert any(r.startswith('ros-jazzy-rclpy') for r in ros_reqs)


@pytest.mark.parametrize('name', ROS_EXECUTABLES)
def test_ros_exec_scripts_are_executable_shell(name):
    path = os.path.join(REPO_ROOT, 'ros_exec', name)
    assert os.stat(path).st_mode & stat.S_IXUSR, f'{path} lost its executable bit'
    with open(path, encoding='utf-8') as f:
        text = f.read()
    assert text.startswith('#!/bin/sh\n')
    assert f'exec "$exe" {name} "$@"' in text
    run(['sh', '-n', path])


def test_ci_run_calls_make_test():
    with open(os.path.join(REPO_ROOT, '.ci', 'run'), encoding='utf-8') as f:
        text = f.read()
    assert 'set -euo pipefail' in text
    assert any(line.strip() == 'make test' for line in text.splitlines())


# --------------------------------------------------------------------------- cli

def sutton_rl_cmd() -> list[str]:
    """Run the checkout's cli in a subprocess (works with or without an install)."""
    return [sys.executable, '-m', 'sutton_rl.apps.cli']


def checkout_env() -> dict:
    env = dict(os.environ)
    env['PYTHONPATH'] = REPO_ROOT + os.pathsep + env.get('PYTHONPATH', '')
    env.pop('SUTTON_RL_DRY_RUN', None)
    return env


def test_help_lists_commands():
    proc = run(sutton_rl_cmd() + ['--help'], env=checkout_env())
    for name in ('demo', 'learner', 'plant', 'experiment_manager', 'sweep', 'analyze'):
        assert f'  {name} ' in proc.stdout
    assert proc.stdout.startswith('usage: sutton-rl <command>')


def test_no_args_prints_usage_and_exits_2():
    proc = run(sutton_rl_cmd(), env=checkout_env(), check=False)
    assert proc.returncode == 2
    assert 'usage: sutton-rl' in proc.stderr


def test_version():
    proc = run(sutton_rl_cmd() + ['--version'], env=checkout_env())
    assert proc.stdout.strip() == f'sutton-rl {__version__}'


def test_unknown_command_exits_2_with_message():
    proc = run(sutton_rl_cmd() + ['no-such-command', '--x'], env=checkout_env(), check=False)
    assert proc.returncode == 2
    assert "unknown command 'no-such-command'" in proc.stderr
    assert 'Traceback' not in proc.stderr
    proc = run(sutton_rl_cmd() + ['--bogus'], env=checkout_env(), check=False)
    assert proc.returncode == 2 and 'Traceback' not in proc.stderr


def test_help_does_not_import_heavy_modules():
    code = ('import contextlib, io, sys, sutton_rl.apps.cli as c\n'
            'with contextlib.redirect_stdout(io.StringIO()):\n'
            '    assert c.main(["--help"]) == 0\n'
            'heavy = ["numpy", "numba", "rclpy", "matplotlib", "yaml", "mcap", "rosbags"]\n'
            'print("HEAVY=" + ",".join(m for m in heavy if m in sys.modules))\n')
    proc = run([sys.executable, '-c', code], env=checkout_env())
    assert proc.stdout.strip() == 'HEAVY=', proc.stdout


def test_missing_module_is_not_available(monkeypatch, capsys):
    monkeypatch.setitem(cli.COMMANDS, 'ghost',
                        cli.Command('sutton_rl._no_such_module_xyz', 'main', 'test'))
    assert cli.main(['ghost', 'a']) == 2
    err = capsys.readouterr().err
    assert "command 'ghost' is not available in this version" in err


def test_missing_function_is_not_available(monkeypatch, capsys):
    monkeypatch.setitem(cli.COMMANDS, 'ghost', cli.Command('sutton_rl.apps.cli', 'no_such_main', 't'))
    assert cli.main(['ghost']) == 2
    assert 'not available in this version' in capsys.readouterr().err


def test_missing_dependency_is_reported(tmp_path, monkeypatch, capsys):
    (tmp_path / 'needs_dep_xyz.py').write_text('import dependency_that_is_absent_xyz\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(cli.COMMANDS, 'dep', cli.Command('needs_dep_xyz', 'main', 't'))
    assert cli.main(['dep']) == 2
    err = capsys.readouterr().err
    assert "Python module 'dependency_that_is_absent_xyz' is not installed" in err


def test_arguments_pass_through_unchanged(tmp_path, monkeypatch):
    (tmp_path / 'echo_target_xyz.py').write_text(
        'import sys\nseen = []\n'
        'def main(argv):\n    seen.append((list(argv), list(sys.argv)))\n    return 7\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(cli.COMMANDS, 'echo', cli.Command('echo_target_xyz', 'main', 't'))
    monkeypatch.setattr(sys, 'argv', list(sys.argv))
    args = ['--help', '--ros-args', '-r', '__node:=n', '-p', 'alpha:=0.5', '--', 'x']
    assert cli.main(['echo', *args]) == 7
    import echo_target_xyz
    assert echo_target_xyz.seen == [(args, ['sutton-rl echo', *args])]


def test_dry_run_prints_target():
    proc = run(sutton_rl_cmd() + ['--dry-run', 'plant', '--ros-args', '-p', 'env:=acrobot'],
               env=checkout_env())
    info = parse_dry_run(proc.stdout)
    assert info['target'] == 'sutton_rl.ros.plant:main'
    assert info['argv'] == repr(['--ros-args', '-p', 'env:=acrobot'])


# --------------------------------------------------------------------------- pip

def current_dist_or_none():
    try:
        return importlib.metadata.distribution(PACKAGE)
    except importlib.metadata.PackageNotFoundError:
        return None


def test_installed_entry_points_are_only_sutton_rl():
    dist = current_dist_or_none()
    if dist is None:
        pytest.skip('sutton_rl is not installed in this environment (run via make test)')
    scripts = {ep.name for ep in dist.entry_points if ep.group in ('console_scripts', 'gui_scripts')}
    assert scripts == {'sutton-rl'}


def test_venv_bin_has_sutton_rl_and_no_generic_names():
    """The environment running the tests (make test: .venv, editable install)."""
    if current_dist_or_none() is None:
        pytest.skip('sutton_rl is not installed in this environment (run via make test)')
    bindir = sysconfig.get_path('scripts')
    assert is_executable_file(os.path.join(bindir, 'sutton-rl'))
    for name in ROS_EXECUTABLES:
        assert not os.path.exists(os.path.join(bindir, name)), f'generic {name} on PATH'


def can_build_wheels_here() -> bool:
    """setuptools with bdist_wheel (>= 70.1, or the wheel package) is importable."""
    for mod in ('setuptools.command.bdist_wheel', 'wheel.bdist_wheel'):
        try:
            __import__(mod)
        except ImportError:
            continue
        return True
    return False


@pytest.fixture(scope='module')
def pip_prefix(tmp_path_factory):
    """A non-editable ``pip install`` of a copy of the checkout into a fresh prefix."""
    tmp = tmp_path_factory.mktemp('pip')
    src = copy_checkout(str(tmp / 'src'))
    prefix = str(tmp / 'prefix')
    cmd = [sys.executable, '-m', 'pip', 'install', '--no-deps', '--no-compile', '--ignore-installed',
           '--disable-pip-version-check', '-q', '--prefix', prefix]
    if can_build_wheels_here():
        cmd.append('--no-build-isolation')  # no download needed
    run(cmd + [src], timeout=BUILD_TIMEOUT)
    yield prefix
    shutil.rmtree(tmp, ignore_errors=True)


@pytest.mark.slow  # a pip install: ~3 s
def test_pip_bin_has_only_sutton_rl(pip_prefix):
    assert sorted(os.listdir(os.path.join(pip_prefix, 'bin'))) == ['sutton-rl']
    assert is_executable_file(os.path.join(pip_prefix, 'bin', 'sutton-rl'))


@pytest.mark.slow  # a pip install: ~3 s
def test_pip_installs_ros_layout(pip_prefix):
    for name in ROS_EXECUTABLES:
        assert is_executable_file(os.path.join(pip_prefix, 'lib', PACKAGE, name)), name
    share = os.path.join(pip_prefix, 'share')
    assert os.path.isfile(os.path.join(share, 'ament_index', 'resource_index', 'packages', PACKAGE))
    assert os.path.isfile(os.path.join(share, PACKAGE, 'package.xml'))
    for rel in glob.glob('config/*.yaml', root_dir=REPO_ROOT) + glob.glob('launch/*.py',
                                                                          root_dir=REPO_ROOT):
        assert os.path.isfile(os.path.join(share, PACKAGE, rel)), rel


@pytest.mark.slow  # a pip install: ~3 s
def test_pip_ros_exec_runs_installed_cli(pip_prefix, monkeypatch):
    pytest.importorskip('ament_index_python')
    site = os.path.join(pip_prefix, 'lib', PYVER, 'site-packages')
    env = dry_run_env(site, pip_prefix)
    monkeypatch.setenv('AMENT_PREFIX_PATH', env['AMENT_PREFIX_PATH'])
    exe = ros2_run_lookup(PACKAGE, 'learner')
    assert exe == os.path.join(pip_prefix, 'lib', PACKAGE, 'learner')
    proc = run([exe, '--ros-args', '-r', '__node:=l1'], env=env)
    info = parse_dry_run(proc.stdout)
    assert info['target'] == 'sutton_rl.ros.learner:main'
    assert info['argv'] == repr(['--ros-args', '-r', '__node:=l1'])
    assert info['package'] == os.path.join(site, PACKAGE)


# --------------------------------------------------------------------------- colcon

def colcon_cmd() -> list[str] | None:
    try:
        import colcon_core  # noqa: F401
        import colcon_ros  # noqa: F401
    except ImportError:
        return None
    return [sys.executable, '-m', 'colcon']


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    """``colcon build`` of the checkout into a temporary build/install/log base."""
    colcon = colcon_cmd()
    if colcon is None:
        pytest.skip('colcon-core/colcon-ros not installed (pip install -r requirements-dev.txt)')
    tmp = tmp_path_factory.mktemp('colcon')
    before = checkout_litter()
    started = time.monotonic()
    # --packages-select (colcon-package-selection) as docs/INSTALL.md and `make colcon` use it.
    run(colcon + ['--log-base', str(tmp / 'log'), 'build', '--paths', REPO_ROOT, '--packages-select', PACKAGE,
                  '--build-base', str(tmp / 'build'), '--install-base', str(tmp / 'install'),
                  '--event-handlers', 'console_direct-'],
        cwd=str(tmp), timeout=BUILD_TIMEOUT)
    elapsed = time.monotonic() - started
    after = checkout_litter()
    yield {'prefix': str(tmp / 'install' / PACKAGE), 'before': before, 'after': after,
           'seconds': elapsed}
    shutil.rmtree(tmp, ignore_errors=True)


@pytest.mark.slow  # a colcon build: ~3 s
def test_colcon_leaves_checkout_clean(colcon_install):
    new = colcon_install['after'] - colcon_install['before']
    assert not new, f'colcon build left {sorted(new)} in the checkout'


@pytest.mark.slow  # a colcon build: ~3 s
def test_colcon_install_layout(colcon_install, monkeypatch):
    pytest.importorskip('ament_index_python')
    from ament_index_python import get_package_prefix, get_package_share_directory
    prefix = colcon_install['prefix']
    monkeypatch.setenv('AMENT_PREFIX_PATH',
                       prefix + os.pathsep + os.environ.get('AMENT_PREFIX_PATH', ''))
    assert get_package_prefix(PACKAGE) == prefix
    for name in ROS_EXECUTABLES:
        path = os.path.join(get_package_prefix(PACKAGE), 'lib', PACKAGE, name)
        assert is_executable_file(path), path
    # under colcon, setup.cfg puts the console script in lib/sutton_rl, not bin/
    assert is_executable_file(os.path.join(prefix, 'lib', PACKAGE, 'sutton-rl'))
    assert not os.path.exists(os.path.join(prefix, 'bin', 'learner'))
    share = get_package_share_directory(PACKAGE)
    assert os.path.isfile(os.path.join(share, 'package.xml'))
    for rel in glob.glob('config/*.yaml', root_dir=REPO_ROOT) + glob.glob('launch/*.py',
                                                                          root_dir=REPO_ROOT):
        assert os.path.isfile(os.path.join(share, rel)), rel


@pytest.mark.slow  # a colcon build: ~3 s
def test_colcon_writes_the_setup_scripts(colcon_install):
    """colcon-common-extensions: ``source install/setup.bash`` (colcon-bash) works."""
    install = os.path.dirname(colcon_install['prefix'])
    for name in ('setup.bash', 'local_setup.bash', 'setup.sh'):
        assert os.path.isfile(os.path.join(install, name)), name
    proc = run(['bash', '-c', f'source "{install}/local_setup.bash" && echo "$AMENT_PREFIX_PATH"'])
    assert colcon_install['prefix'] in proc.stdout.split(os.pathsep)[0]


@pytest.mark.slow  # a colcon build: ~3 s
def test_colcon_installed_config_names_resolve_in_the_share(colcon_install, tmp_path):
    """A bare config name (``-p config_file:=mountain_car.yaml``) outside the checkout: found in an
    installed ``share/sutton_rl/config``; a missing one lists the colcon install's share among the places."""
    pytest.importorskip('ament_index_python')
    prefix = colcon_install['prefix']
    env = dry_run_env(os.path.join(prefix, 'lib', PYVER, 'site-packages'), prefix)
    env.pop('SUTTON_RL_DRY_RUN')
    code = ('import sys\nfrom sutton_rl.experiment import resolve_config\n'
            'from sutton_rl.core.config import ConfigError\n'
            'print(resolve_config("mountain_car.yaml"))\n'
            'try:\n    resolve_config("config/no_such.yaml")\nexcept ConfigError as exc:\n    print(exc)\n')
    out = run([sys.executable, '-c', code], env=env, cwd=str(tmp_path)).stdout.splitlines()
    found = out[0]
    assert found.endswith(os.path.join('share', PACKAGE, 'config', 'mountain_car.yaml')), found
    assert not found.startswith(REPO_ROOT + os.sep), found
    assert os.path.join(prefix, 'share', PACKAGE, 'config', 'no_such.yaml') in out[1], out[1]
    assert str(tmp_path / 'config' / 'no_such.yaml') in out[1], out[1]  # the working directory first


@pytest.mark.slow  # a colcon build: ~3 s
@pytest.mark.parametrize('name', ROS_EXECUTABLES)
def test_colcon_ros2_run_emulated(colcon_install, monkeypatch, name):
    """``ros2 run sutton_rl <name> --ros-args ...`` as ros2run does it: look the
    executable up through the ament index, run ``[path] + argv``."""
    pytest.importorskip('ament_index_python')
    prefix = colcon_install['prefix']
    site = os.path.join(prefix, 'lib', PYVER, 'site-packages')
    env = dry_run_env(site, prefix)
    monkeypatch.setenv('AMENT_PREFIX_PATH', env['AMENT_PREFIX_PATH'])
    exe = ros2_run_lookup(PACKAGE, name)
    assert exe == os.path.join(prefix, 'lib', PACKAGE, name)
    argv = ['--ros-args', '-r', f'__node:={name}_1', '-p', 'seed:=3']
    proc = run([exe, *argv], env=env)
    info = parse_dry_run(proc.stdout)
    assert info['target'] == '%s:%s' % cli.COMMANDS[name][:2]
    assert info['argv'] == repr(argv)
    assert info['package'] == os.path.join(site, PACKAGE), 'did not run the colcon-installed code'
