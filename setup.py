"""Build script for the ``sutton_rl`` ament_python package.

The same file serves ``colcon build`` (ROS 2) and ``pip install`` (no ROS):

* ``sutton-rl`` is the only program pip puts on the user's PATH (``bin/``).
  Under colcon, ``setup.cfg``'s ``install_scripts`` puts it in
  ``<prefix>/lib/sutton_rl/`` instead.
* The ROS-style executables (``learner``, ``plant``, ...) are tiny shell
  scripts in ``ros_exec/`` installed as data files into
  ``<prefix>/lib/sutton_rl/``, where ``ros2 run`` and launch files look for
  them. Each one runs ``sutton-rl <name> "$@"`` of the same install.

ROS Python packages (rclpy, std_msgs, ...) are deliberately NOT in
``install_requires``: on a ROS machine they come from apt, elsewhere from
``requirements-ros.txt`` (see the Makefile).
"""

import glob
import os
import re

from setuptools import find_packages, setup

PACKAGE = 'sutton_rl'
HERE = os.path.dirname(os.path.abspath(__file__))

# setup.py runs with the package root as the current directory (pip, colcon);
# data_files paths must stay relative for wheels, so chdir to be sure.
os.chdir(HERE)

ROS_EXECUTABLES = ('learner', 'plant', 'plant_host', 'record', 'experiment_manager', 'demo', 'check_plant',
                   'adapter', 'watch')


def read_version():
    with open(os.path.join(PACKAGE, '__init__.py'), encoding='utf-8') as f:
        match = re.search(r"^__version__\s*=\s*['\"]([^'\"]+)['\"]", f.read(), re.M)
    if not match:
        raise RuntimeError('sutton_rl/__init__.py has no __version__')
    return match.group(1)


def files(pattern):
    """Sorted files matching ``pattern`` (an empty list is fine)."""
    return sorted(p for p in glob.glob(pattern) if os.path.isfile(p))


data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
    ('share/' + PACKAGE, ['package.xml']),
    ('lib/' + PACKAGE, ['ros_exec/' + name for name in ROS_EXECUTABLES]),
]
for subdir, pattern in (('config', 'config/*.yaml'), ('config/adapters', 'config/adapters/*.yaml'),
                        ('launch', 'launch/*.py')):
    found = files(pattern)
    if found:
        data_files.append(('share/%s/%s' % (PACKAGE, subdir), found))

setup(
    name=PACKAGE,
    version=read_version(),
    description='Sutton (1996) sparse coarse coding: tile-coding Sarsa(lambda) as ROS 2 nodes',
    license='MIT',
    python_requires='>=3.10',
    packages=find_packages(include=['sutton_rl', 'sutton_rl.*', 'sutton_rl_env', 'sutton_rl_env.*']),
    data_files=data_files,
    # The paper's numbers (sutton_rl.results.paper): reports compare with them, not with docs/.
    package_data={'sutton_rl.results': ['paper.json']},
    install_requires=[
        'numpy',
        'numba>=0.68',
        'pyyaml',
        'matplotlib',
        'mcap',
        'mcap-ros2-support',
        'rosbags>=0.11',
    ],
    # The Gymnasium layer (sutton_rl_env.gym, the gymnasium_id plant) and sweeps on a Ray
    # cluster (sutton-rl sweep --ray / --submit: sutton_rl.sweep.ray_backend, ray_jobs): optional; the core, the
    # plants, the nodes and local sweeps work without them.
    # sutton-rl watch (sutton_rl.ros.watch): the Foxglove SDK, pinned (it speaks foxglove.sdk.v1).
    extras_require={'gym': ['gymnasium>=1,<2'], 'ray': ['ray[default]>=2.10,<3'], 'watch': ['foxglove-sdk==0.30.0']},
    zip_safe=True,
    entry_points={
        'console_scripts': [
            'sutton-rl = sutton_rl.apps.cli:main',
        ],
    },
)
