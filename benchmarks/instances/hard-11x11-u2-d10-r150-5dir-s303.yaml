# A copy of instances/hard/hard-11x11-u2-d10-r150-5dir.yaml with other device positions
# (devices.seed 303): the sparse 2-UAV instance of benchmarks/dqn.py targets, never tuned on.
name: hard-11x11-u2-d10-r150-5dir-s303
grid: {size: 11, cell_m: 100}
horizon: 100
directions: 5
uav: {count: 2}
devices:
  count: 10
  seed: 303
  weights: [1, 5, 5, 3, 1, 1, 1, 1, 5, 1]
  coverage_radius_m: 150
energy: {battery_j: 7500, quanta: 150}   # same 3/5 quanta per slot, a smaller battery
