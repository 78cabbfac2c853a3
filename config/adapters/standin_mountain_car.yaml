description: >
  The topic adapter's file for the stand-in robot of test/support/standin_robot.py: mountain
  car behind sensor_msgs/JointState (joint "car": position x, velocity v) and
  geometry_msgs/Twist (linear.x is the throttle -1, 0, +1), reset by std_srvs/Empty on
  reset_simulation. The stand-in is stepped (one physics step per command), so the adapter
  runs in lock-step; the learner's config is config/standin_mountain_car.yaml.
    sutton-rl adapter --ros-args -p config_file:=adapters/standin_mountain_car.yaml
mode: lockstep               # a stepped simulator: a step completes with the reply to its command
rate_hz: 20.0                # realtime mode only (the stand-in's -p mode:=free)
action_timeout: 0.5          # realtime mode only
safe_action: 1               # zero throttle
plant_timeout: 2.0           # a topic silent this long (wall clock) aborts the trial
topics:
  joint_states: {type: sensor_msgs/msg/JointState, max_age: 1.0}
  cmd_vel: {type: geometry_msgs/msg/Twist}
observation:                 # topic.field paths (a block list: [ ] inside a flow list would be YAML syntax)
  - joint_states.position[0]
  - joint_states.velocity[0]
action:
  cmd_vel.linear.x: [-1.0, 0.0, 1.0]
reward: {per_step: -1.0}
goal: {low: [0.5, -.inf], high: [.inf, .inf]}   # the top of the right hill: terminal
reset: {service: reset_simulation, type: std_srvs/srv/Empty}
