# Hard instance: radius 300 m on a 15x15 grid, 2 UAV(s), 16 devices with unequal
# weights, horizon 120, longer than one battery flies (battery/3 slots at 3 quanta): it binds.
name: hard-15x15-u2-d16-r300-5dir
grid: {size: 15, cell_m: 100}
horizon: 120
directions: 5
uav: {count: 2}
devices:
  count: 16
  seed: 6
  weights: [2, 5, 2, 1, 1, 1, 3, 2, 1, 5, 1, 1, 1, 1, 1, 1]
  coverage_radius_m: 300
energy: {battery_j: 6000, quanta: 120}   # same 3/5 quanta per slot, a smaller battery
