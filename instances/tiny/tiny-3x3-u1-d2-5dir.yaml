name: tiny-3x3-u1-d2-5dir
grid: {size: 3, cell_m: 100}
horizon: 8
directions: 5
uav: {count: 1}
devices: {cells: [[1, 1], [2, 1]], coverage_radius_m: 100}
