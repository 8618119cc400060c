name: tiny-3x3-u2-d3-5dir-r100
grid: {size: 3, cell_m: 100}
horizon: 6
directions: 5
uav: {count: 2, start_depots: [0, 3]}
devices: {cells: [[1, 0], [1, 1], [2, 1]], coverage_radius_m: 100}
