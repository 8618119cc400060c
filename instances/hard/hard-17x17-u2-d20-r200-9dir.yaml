# Hard instance: radius 200 m on a 17x17 grid, 2 UAV(s), 20 devices with unequal
# weights, horizon 120, longer than one battery flies (battery/3 slots at 3 quanta): it binds.
name: hard-17x17-u2-d20-r200-9dir
grid: {size: 17, cell_m: 100}
horizon: 120
directions: 9
uav: {count: 2}
devices:
  count: 20
  seed: 5
  weights: [1, 3, 5, 5, 3, 1, 3, 2, 2, 1, 1, 1, 3, 5, 1, 2, 2, 3, 1, 1]
  coverage_radius_m: 200
