# Multi-UAV and hard, of modest size: 2 UAVs on a 13x13 grid, 10 devices with unequal weights,
# radius 200 m, horizon 80 (longer than one battery flies): the UAVs must split the devices.
name: multi-13x13-u2-d10-r200-9dir
grid: {size: 13, cell_m: 100}
horizon: 80
directions: 9
uav: {count: 2}
devices:
  count: 10
  seed: 5
  weights: [1, 3, 2, 5, 2, 1, 4, 2, 3, 1]
  coverage_radius_m: 200
