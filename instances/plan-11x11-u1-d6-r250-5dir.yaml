# Planning matters: radius 250 m on the paper's 11x11 grid, 1 UAV with 5 directions (no
# diagonals), 6 devices with unequal weights, horizon 80: longer than one battery flies at
# 3 quanta a slot, so the planner must also spend the battery well.
name: plan-11x11-u1-d6-r250-5dir
horizon: 80
directions: 5
uav: {count: 1}
devices:
  count: 6
  seed: 11
  weights: [2, 1, 4, 1, 3, 2]
  coverage_radius_m: 250
