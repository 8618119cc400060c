# Hard instance: radius 400 m on a 21x21 grid, 3 UAV(s), 24 devices with unequal
# weights, horizon 300, longer than one battery flies (battery/3 slots at 3 quanta): it binds.
name: hard-21x21-u3-d24-r400-9dir
grid: {size: 21, cell_m: 100}
horizon: 300
directions: 9
uav: {count: 3}
devices:
  count: 24
  seed: 3
  weights: [2, 1, 1, 1, 3, 1, 2, 5, 2, 5, 1, 1, 1, 1, 2, 3, 3, 3, 5, 2, 1, 2, 2, 3]
  coverage_radius_m: 400
