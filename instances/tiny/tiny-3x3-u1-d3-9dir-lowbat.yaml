name: tiny-3x3-u1-d3-9dir-lowbat
grid: {size: 3, cell_m: 100}
horizon: 10
directions: 9
uav: {count: 1}
devices: {cells: [[1, 0], [1, 2], [2, 1]], weights: [1.0, 2.0, 0.5], coverage_radius_m: 100}
energy: {battery_j: 1000, quanta: 20}
