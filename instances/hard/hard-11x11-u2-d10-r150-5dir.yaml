# Hard instance: radius 150 m on a 11x11 grid, 2 UAV(s), 10 devices with unequal
# weights, horizon 100, longer than one battery flies (battery/3 slots at 3 quanta): it binds.
name: hard-11x11-u2-d10-r150-5dir
grid: {size: 11, cell_m: 100}
horizon: 100
directions: 5
uav: {count: 2}
devices:
  count: 10
  seed: 8
  weights: [1, 5, 5, 3, 1, 1, 1, 1, 5, 1]
  coverage_radius_m: 150
energy: {battery_j: 7500, quanta: 150}   # same 3/5 quanta per slot, a smaller battery
