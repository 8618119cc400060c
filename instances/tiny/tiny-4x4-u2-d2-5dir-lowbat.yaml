name: tiny-4x4-u2-d2-5dir-lowbat
grid: {size: 4, cell_m: 100}
horizon: 8
directions: 5
uav: {count: 2, start_depots: [0, 3]}
devices: {cells: [[1, 1], [2, 3]], weights: [1.0, 1.5], coverage_radius_m: 100}
energy: {battery_j: 1000, quanta: 20}
