name: tiny-3x3-u2-d2-9dir-lowbat
grid: {size: 3, cell_m: 100}
horizon: 8
directions: 9
uav: {count: 2}
devices: {cells: [[1, 1], [2, 1]], weights: [1.0, 3.0], coverage_radius_m: 0}
energy: {battery_j: 1000, quanta: 20}
