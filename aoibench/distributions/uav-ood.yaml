# The out-of-distribution test of the generalising policy: larger grids, fleets and device
# sets and a longer horizon than anything in uav-mixed (the policy never trains on these).
name: uav-ood
grid: {min: 25, max: 31}
uavs: {min: 5, max: 6}
devices: {min: 40, max: 60}
placement: [uniform, clustered]
weights: {min: 1, max: 5}
radius_m: {min: 150, max: 450}
horizon: {min: 150, max: 150}
directions: [5, 9]
battery_per_slot: {min: 2.0, max: 6.0}
splits:
  train: {seed: 11}
  validation: {seed: 4322, count: 16}
  test: {seed: 1235, count: 40}
