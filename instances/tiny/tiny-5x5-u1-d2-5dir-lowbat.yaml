name: tiny-5x5-u1-d2-5dir-lowbat
grid: {size: 5, cell_m: 100}
horizon: 12
directions: 5
uav: {count: 1}
devices: {cells: [[2, 2], [3, 4]], coverage_radius_m: 100}
energy: {battery_j: 1000, quanta: 25}
