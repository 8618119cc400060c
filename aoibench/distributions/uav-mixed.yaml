# The training distribution of the generalising policy (`aoibench train --distribution`).
# Grids 11-21, 1-4 UAVs, 5-30 devices with unequal integer weights 1-5, placed uniformly or in
# clusters, coverage radius 150-450 m, horizon 60-120, 5 and 9 directions, and a battery of
# 2-6 quanta per slot of the horizon: below ~3 it binds before the horizon (flying costs 3,
# hovering 5), above 5 it never does.
name: uav-mixed
grid: {min: 11, max: 21}
uavs: {min: 1, max: 4}
devices: {min: 5, max: 30}
placement: [uniform, clustered]
weights: {min: 1, max: 5}
radius_m: {min: 150, max: 450}
horizon: {min: 60, max: 120}
directions: [5, 9]
battery_per_slot: {min: 2.0, max: 6.0}
splits:
  train: {seed: 1}
  validation: {seed: 4321, count: 32}
  test: {seed: 1234, count: 200}
