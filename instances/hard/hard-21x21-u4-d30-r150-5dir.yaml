# Hard instance: radius 150 m on a 21x21 grid, 4 UAV(s), 30 devices with unequal
# weights, horizon 200, longer than one battery flies (battery/3 slots at 3 quanta): it binds.
name: hard-21x21-u4-d30-r150-5dir
grid: {size: 21, cell_m: 100}
horizon: 200
directions: 5
uav: {count: 4}
devices:
  count: 30
  seed: 2
  weights: [2, 1, 2, 2, 1, 5, 1, 1, 1, 3, 3, 2, 1, 5, 5, 2, 3, 5, 1, 1, 1, 1, 2, 1, 5, 3, 5, 2, 2, 5]
  coverage_radius_m: 150
