description: >
  The learner's config for the stand-in robot (test/support/standin_robot.py) served by the
  topic adapter (config/adapters/standin_mountain_car.yaml, docs/ROBOTS.md): the project does
  not know this plant, so the interface (2 observations, 3 actions) and the tile bounds are
  given here. The bounds are mountain car's (position in [-1.2, 0.5], velocity in
  [-0.07, 0.07]); the agent is config/mountain_car.yaml's (10 tilings of 9x9, alpha = 0.5,
  lambda = 0.9, epsilon = 0, Q0 = 0).
    sutton-rl learner --ros-args -p config_file:=standin_mountain_car.yaml
task:
  name: standin_mountain_car
  interface: {obs_dim: 2, n_actions: 3}
  max_steps: 5000
agent:
  alpha: 0.5
  lambda: 0.9
  epsilon: 0.0
  q0: 0.0
  trace: replace
  tiles:
    low: [-1.2, -0.07]
    high: [0.5, 0.07]
    tilings:
      - {dims: [0, 1], intervals: [9, 9], count: 10}
trials: 100
runs: 1
seed: 1996
