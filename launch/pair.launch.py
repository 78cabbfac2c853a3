"""Launch a plant and a learner on it, in one namespace: the pair every task file includes.

    ros2 launch sutton_rl pair.launch.py task:=mountain_car|puddle_world|acrobot
        [namespace:=pair1] [mode:=lockstep|realtime] [seed:=0] [variant:=NAME]
        [rate_hz:=5.0] [safe_action:=-1] [params_file:=FILE] [use_sim_time:=false] [clock_dt:=0.0]
        [sigterm_timeout:=15]

Both nodes get ``config_file`` = ``<share>/sutton_rl/config/<task>.yaml`` (``variant`` picks
one of its variants, empty for none): the plant (``sutton_rl plant``) takes the task and its
dynamics from it, the learner (``sutton_rl learner``) its agent, trials and step limit.
Both get ``seed``, so the pair reproduces the in-process runner's run with that seed. All
topic names are relative, so ``namespace`` moves the pair as a whole. Puddle world has no
zero action: real-time mode there needs ``safe_action:=0..3``.

``params_file`` is a ROS parameter file given to both nodes after the launch arguments, so a
value it sets **wins** over the launch argument of the same name (``/**:`` sections reach
both nodes, ``/**/plant:`` and ``/**/learner:`` one each; neither warns about the other's).
``use_sim_time`` reaches both nodes.  ``clock_dt`` > 0 makes the (lock-step) plant publish the
pair's simulated time on ``<namespace>/clock``, ``clock_dt`` seconds a step, and remaps both
nodes' ``/clock`` to it (so two pairs on one domain keep two clocks); with ``use_sim_time:=true``
they then follow it.  With ``clock_dt:=0`` and ``use_sim_time:=true`` they follow the
domain's ``/clock`` (a simulator's).

Written against the launch API of ROS 2 Jazzy (launch 3.4, launch_ros 0.26): a parameter
value that is a list of strings and substitutions is one string, their concatenation.
"""

from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription

ARGUMENTS = {
    'task': ('mountain_car', 'plant to simulate: mountain_car, puddle_world or acrobot'),
    'namespace': ('', 'namespace of the plant/learner pair'),
    'mode': ('lockstep', 'plant timing: lock-step, or real-time at rate_hz'),
    'seed': ('0', 'run seed (plant start/noise streams, learner streams)'),
    'variant': ('', 'variant of config/<task>.yaml (empty: none)'),
    'rate_hz': ('5.0', 'real-time mode: plant steps per second'),
    'safe_action': ('-1', 'real-time mode: action applied when the learner is silent (-1: zero action)'),
    'params_file': ('', 'ROS parameter file for both nodes; its values win over these arguments (empty: none)'),
    'use_sim_time': ('false', 'both nodes follow /clock (with clock_dt > 0: the pair\'s own clock)'),
    'clock_dt': ('0.0', 'lock-step plant: simulated seconds per step, published on <namespace>/clock (0: none)'),
    'sigterm_timeout': ('15', "seconds from Ctrl-C to SIGTERM: over a node's own bounded end (12.5 s, see "
                              "sutton_rl/ros/main.py), so a loaded machine's clean end is not cut short"),
}


def _pair(context):
    """The plant and learner nodes, once the arguments are known (a params file only when one is given)."""
    arg = LaunchConfiguration
    namespace = arg('namespace')
    # <share>/sutton_rl/config/<task>.yaml, one string (see the module docstring).
    config_file = ParameterValue([FindPackageShare('sutton_rl'), '/config/', arg('task'), '.yaml'], value_type=str)
    variant = ParameterValue(arg('variant'), value_type=str)
    seed = ParameterValue(arg('seed'), value_type=int)
    sim_time = ParameterValue(arg('use_sim_time'), value_type=bool)
    clock_dt = float(arg('clock_dt').perform(context))
    params_file = arg('params_file').perform(context)
    files = [params_file] if params_file else []  # after the arguments' dict: the file's values win
    clock = [('/clock', 'clock')] if clock_dt > 0 else []  # the pair's own clock, in its namespace
    plant = Node(
        package='sutton_rl',
        executable='plant',
        name='plant',
        namespace=namespace,
        output='screen',
        parameters=[{
            'config_file': config_file,
            'variant': variant,
            'mode': arg('mode'),
            'seed': seed,
            'rate_hz': ParameterValue(arg('rate_hz'), value_type=float),
            'safe_action': ParameterValue(arg('safe_action'), value_type=int),
            'clock_dt': clock_dt,
            'use_sim_time': sim_time,
        }, *files],
        remappings=clock,
        sigterm_timeout=arg('sigterm_timeout'),
    )
    learner = Node(
        package='sutton_rl',
        executable='learner',
        name='learner',
        namespace=namespace,
        output='screen',
        parameters=[{
            'config_file': config_file,
            'variant': variant,
            'seed': seed,
            'use_sim_time': sim_time,
        }, *files],
        remappings=clock,
        sigterm_timeout=arg('sigterm_timeout'),
    )
    return [plant, learner]


def generate_launch_description():
    declared = [DeclareLaunchArgument(name, default_value=default, description=doc)
                for name, (default, doc) in ARGUMENTS.items()]
    return LaunchDescription([*declared, OpaqueFunction(function=_pair)])
