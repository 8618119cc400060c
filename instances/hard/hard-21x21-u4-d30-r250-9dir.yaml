# Hard instance: radius 250 m on a 21x21 grid, 4 UAV(s), 30 devices with unequal
# weights, horizon 150, longer than one battery flies (battery/3 slots at 3 quanta): it binds.
name: hard-21x21-u4-d30-r250-9dir
grid: {size: 21, cell_m: 100}
horizon: 150
directions: 9
uav: {count: 4}
devices:
  count: 30
  seed: 1
  weights: [1, 5, 3, 1, 1, 3, 1, 2, 3, 1, 1, 5, 3, 5, 1, 1, 1, 5, 3, 1, 5, 5, 1, 3, 1, 2, 2, 1, 3, 5]
  coverage_radius_m: 250
