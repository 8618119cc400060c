# Planning matters: radius 300 m (against 979 m for the paper's radio) on the paper's 11x11 grid,
# 1 UAV, 8 devices with unequal weights: a device is covered only from nearby cells, so where the
# UAV flies decides what it can deliver.
name: plan-11x11-u1-d8-r300-9dir
horizon: 60
directions: 9
uav: {count: 1}
devices:
  count: 8
  seed: 3
  weights: [1, 3, 2, 5, 1, 2, 4, 2]
  coverage_radius_m: 300
