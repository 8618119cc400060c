# A small fixed-shape distribution for the bring-your-own-policy example: a plain MLP policy
# reads a fixed-size observation (5U + D + 1) and acts in MultiDiscrete([directions, D + 1] * U),
# so U, D and the directions are fixed; the grid, the device layout, the radius and the
# battery vary from instance to instance.
name: byo-small
grid: {min: 7, max: 9}
uavs: {min: 1, max: 1}
devices: {min: 4, max: 4}
placement: [uniform, clustered]
weights: {min: 1, max: 3}
radius_m: {min: 150, max: 300}
horizon: {min: 30, max: 30}
directions: [5]
battery_per_slot: {min: 4.0, max: 6.0}
splits:
  train: {seed: 1}
  validation: {seed: 2, count: 4}
  test: {seed: 3, count: 4}
