# Hard instance: radius 250 m on a 19x19 grid, 3 UAV(s), 30 devices with unequal
# weights, horizon 150, longer than one battery flies (battery/3 slots at 3 quanta): it binds.
name: hard-19x19-u3-d30-r250-5dir
grid: {size: 19, cell_m: 100}
horizon: 150
directions: 5
uav: {count: 3}
devices:
  count: 30
  seed: 4
  weights: [3, 5, 1, 3, 1, 1, 1, 1, 3, 1, 1, 3, 1, 3, 1, 2, 5, 3, 1, 5, 1, 1, 1, 2, 3, 3, 5, 5, 3, 1]
  coverage_radius_m: 250
