name: tiny-3x3-u1-d2-9dir-relay
# A noisy channel (-60 dBm) and a battery scaled so that flying costs 2.99 quanta: scheduling
# while flying from a non-centre cell crosses the ceil (3 -> 4 quanta), so the relay term of
# the per-slot cost matters. Small battery: the UAV must land.
grid: {size: 3, cell_m: 100}
horizon: 10
directions: 9
uav: {count: 1}
devices: {cells: [[1, 1], [2, 1]], weights: [1.0, 2.0], coverage_radius_m: 100}
energy: {battery_j: 754.96, quanta: 20}
radio: {noise_dbm: -60}
