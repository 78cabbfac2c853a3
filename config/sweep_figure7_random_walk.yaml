name: figure7_random_walk
description: >
  Figure 7, random walk (upper right panel): TD(lambda) prediction on the 21-state walk
  (config/random_walk.yaml: start in the centre, reward 1 on the right, V(i) = i/22, values
  start at 0, one tile per state), accumulating and replacing traces. The measure is the
  RMS error of the 21 value estimates against the true values after each trial, averaged
  over the first 10 trials and 100 runs. A prediction task has no actions (one action, 0):
  the runner measures the error after every trial and the journal carries it.
tasks:
  - {experiment: random_walk.yaml, measure: rms_error}   # path relative to this file
traces: [accumulate, replace]
lambdas: [0.0, 0.3, 0.5, 0.7, 0.8, 0.9, 0.95, 0.99, 1.0]
alphas: [0.005, 0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.2, 1.5]
runs: 100
trials: 10
first_n: 10
max_steps: 2000         # a fair walk from the centre outlasts 2,000 steps with probability 1.7e-9; the
                         # longest of the sweep's trials took 1,279 (the cap did not bind: the results equal
                         # those at 10,000). The cap bounds the recording at 12 GB (10,000: 61 GB).
capped: count_as_cap
seed: 1996
batch_runs: 256
snapshot_every: 1        # when recorded: the weights after every trial (analyze recomputes the error from them)
