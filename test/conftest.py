"""Shared pytest set-up for sutton_rl.

* Each test session gets its own ``ROS_DOMAIN_ID`` (1..101, never 0), held
  with a lock file so parallel sessions on this machine never share one, checked
  before the first ROS test to have no nodes but the session's (an orphan of a killed
  session, another program: then another id is taken; ``sutton_rl.ros.domain``), and
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: DDS tests of different sessions
  cannot see each other and nothing leaves the host. Both are set in
  ``os.environ`` before any test module is imported, so ``rclpy`` and every
  subprocess a test starts inherit them.
* Tests by layer, one folder each, marked by their folder: ``unit`` (no ROS),
  ``ros`` (rclpy in-process, a private ``Context``), ``dds`` (several processes over
  DDS), ``install`` (pip/colcon layouts), ``cluster`` (Ray instances and clusters: seconds
  to start each). ``make test`` runs every test: ``-m "not dds and not cluster"`` on two
  cores, then ``-m "dds or cluster"`` on two workers (``-n 2 --dist loadgroup``: they mostly
  wait); ``make test-fast`` runs
  ``-m "not dds and not cluster and not slow"`` on two cores (pytest-xdist, ``-n 3 --dist loadgroup``:
  three workers, as its tests wait more than they compute).
* ``@pytest.mark.slow`` (pyproject.toml): seconds of waiting or compiling that guard a behaviour
  ``make test`` checks and ``make test-fast`` leaves out; each one is named in ``make help``
  (``test/unit/test_make_targets.py`` checks).
* Under xdist each worker is a session of its own: its own ``ROS_DOMAIN_ID`` (its own lock).
  The tests of a module with a module-scoped fixture of its own (a sweep, a pip or colcon
  install: seconds to make) go to one worker, which makes it once (``xdist_group``).
  ``support/`` holds what tests import or start (the contract plant, an MCAP writer).
* ``@pytest.mark.requires_ros`` (implied by ``ros`` and ``dds``): the test is skipped
  when ``rclpy`` cannot be imported (no sourced ROS 2 and no ROS wheels).
* The checkout's code is what tests import: the repository root goes first on
  ``sys.path`` unless ``sutton_rl`` already resolves to the checkout.
"""

from __future__ import annotations

import fcntl
import importlib.util
import os
import sys
import tempfile

import pytest

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: ROS 2 domain ids usable on Linux without port clashes: 0..101; 0 is the
#: default everybody uses, so tests stay in 1..101.
DOMAIN_MIN, DOMAIN_MAX = 1, 101

_domain_lock = None  # open file whose flock reserves our domain id
_ros_available: bool | None = None


def _checkout_on_sys_path() -> None:
    spec = importlib.util.find_spec('sutton_rl')
    origin = os.path.realpath(spec.origin) if spec and spec.origin else ''
    if not origin.startswith(os.path.realpath(REPO_ROOT) + os.sep):
        sys.path.insert(0, REPO_ROOT)


def _reserve_domain_id() -> int:
    """A domain id in 1..101 not held by another live test session on this host."""
    global _domain_lock
    span = DOMAIN_MAX - DOMAIN_MIN + 1
    start = os.getpid() % span
    lock_dir = os.path.join(tempfile.gettempdir(), 'sutton_rl-ros-domains')
    os.makedirs(lock_dir, exist_ok=True)
    for i in range(span):
        domain = DOMAIN_MIN + (start + i) % span
        f = open(os.path.join(lock_dir, f'{domain}.lock'), 'w')  # noqa: SIM115 (held open)
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _domain_lock = f
        return domain
    # Every id is held (101 parallel sessions?): fall back to the pid-derived one.
    return DOMAIN_MIN + start


def pytest_configure(config):
    _checkout_on_sys_path()
    sys.path.insert(0, os.path.join(REPO_ROOT, 'test', 'support'))
    os.environ['ROS_DOMAIN_ID'] = str(_reserve_domain_id())
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_STATIC_PEERS', None)
    # ament_index_python needs AMENT_PREFIX_PATH; with the PyPI ROS wheels the
    # venv prefix is the ament prefix (the Makefile sets it too).
    if not os.environ.get('AMENT_PREFIX_PATH') and os.path.isdir(
            os.path.join(sys.prefix, 'share', 'ament_index')):
        os.environ['AMENT_PREFIX_PATH'] = sys.prefix
    config.addinivalue_line(
        'markers', 'requires_ros: needs rclpy (a sourced ROS 2 or the PyPI ROS wheels); '
        'skipped otherwise')
    for layer, text in LAYERS.items():
        config.addinivalue_line('markers', f'{layer}: {text}')


#: The test layers: folder (and marker) -> what its tests need.
LAYERS = {
    'unit': 'pure Python, no ROS (test/unit)',
    'ros': 'rclpy in one process, a private Context (test/ros)',
    'dds': 'several processes over DDS (test/dds)',
    'install': 'pip and colcon install layouts (test/install)',
    'cluster': 'Ray: a local instance, nodes in network namespaces; needs ray (test/cluster, not in test-fast)',
}
_NEEDS_ROS = ('ros', 'dds')


def pytest_collection_modifyitems(config, items):
    root = os.path.join(REPO_ROOT, 'test')
    for item in items:
        rel = os.path.relpath(str(item.path), root)
        layer = rel.split(os.sep, 1)[0]
        if layer in LAYERS:
            item.add_marker(getattr(pytest.mark, layer))
            if layer in _NEEDS_ROS:
                item.add_marker(pytest.mark.requires_ros)
        if _uses_a_module_fixture_of_its_own(item):
            item.add_marker(pytest.mark.xdist_group(rel.replace(os.sep, '/').split('::', 1)[0]))
    _check_domain(config, items)


def _uses_a_module_fixture_of_its_own(item) -> bool:
    """True when ``item`` uses a module-scoped fixture defined in its own module (made once per worker)."""
    info = getattr(item, '_fixtureinfo', None)
    if info is None:
        return False
    module = item.nodeid.split('::', 1)[0]
    return any(defs[-1].scope == 'module' and defs[-1].baseid == module
               for name in item.fixturenames for defs in [info.name2fixturedefs.get(name)] if defs)


def _check_domain(config, items) -> None:
    """A session with ROS tests: its domain must have no nodes but ours, else another is taken.

    The lock keeps our own sessions apart; an orphan of a killed session or another
    program holds no lock, so the domain is probed (sutton_rl.ros.domain) before any test
    runs, and a domain in use is passed over (its lock kept, so it is not tried again).
    """
    if not any(item.get_closest_marker('requires_ros') for item in items) or not ros_available():
        return
    from sutton_rl.ros import domain

    current = int(os.environ['ROS_DOMAIN_ID'])
    others = domain.foreign_nodes(current)
    if not others:
        return
    say = config.pluginmanager.get_plugin('terminalreporter')
    note = (say.write_line if say is not None else print)
    note(f"ROS_DOMAIN_ID={current} is in use by nodes that are not this session's ({', '.join(others[:4])}): "
         "choosing another")
    try:
        lock = domain.reserve([d for d in domain.candidates() if d != current], log=note)
    except RuntimeError as exc:
        pytest.exit(f"{exc}: the ROS tests cannot run apart from other nodes", returncode=pytest.ExitCode.USAGE_ERROR)
    _DOMAIN_LOCKS.append(lock)
    os.environ['ROS_DOMAIN_ID'] = str(lock.domain)
    note(f"ROS_DOMAIN_ID={lock.domain}")


#: Domains taken after the first one was found in use (held for the session, like _domain_lock).
_DOMAIN_LOCKS: list = []


def pytest_unconfigure(config):
    global _domain_lock
    if _domain_lock is not None:
        _domain_lock.close()
        _domain_lock = None


def pytest_report_header(config):
    return (f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} "
            f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')}")


def ros_available() -> bool:
    """True when rclpy imports (checked once per session)."""
    global _ros_available
    if _ros_available is None:
        try:
            import rclpy  # noqa: F401
        except Exception:  # ImportError, or a broken native library
            _ros_available = False
        else:
            _ros_available = True
    return _ros_available


def pytest_runtest_setup(item):
    if item.get_closest_marker('requires_ros') is not None and not ros_available():
        pytest.skip('needs rclpy: source ROS 2 Jazzy or pip install -r requirements-ros.txt')


@pytest.fixture(scope='module')
def ros_context():
    """A private rclpy Context for one test module (never the default one)."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


@pytest.fixture
def own_domain(monkeypatch):
    """A ROS domain of the test's own (reserved and probed empty), in ``ROS_DOMAIN_ID`` for the
    processes it starts: no node of an earlier test (one SIGKILLed stays listed until its lease
    ends), no participant id or shared-memory port an earlier test's processes held, is in it.
    An rclpy context of the test joins it with ``rclpy.init(domain_id=own_domain)``."""
    from sutton_rl.ros import domain

    with domain.reserve([d for d in domain.candidates() if d != int(os.environ['ROS_DOMAIN_ID'])]) as lock:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(lock.domain))
        yield lock.domain


@pytest.fixture(scope='session')
def ros_domain_id() -> int:
    """The ROS_DOMAIN_ID reserved for this test session."""
    return int(os.environ['ROS_DOMAIN_ID'])


@pytest.fixture(scope='session')
def repo_root() -> str:
    return REPO_ROOT
