# Hard instance: radius 150 m on a 13x13 grid, 1 UAV(s), 12 devices with unequal
# weights, horizon 100, longer than one battery flies (battery/3 slots at 3 quanta): it binds.
name: hard-13x13-u1-d12-r150-9dir
grid: {size: 13, cell_m: 100}
horizon: 100
directions: 9
uav: {count: 1}
devices:
  count: 12
  seed: 7
  weights: [1, 3, 5, 2, 5, 2, 1, 3, 2, 2, 2, 1]
  coverage_radius_m: 150
