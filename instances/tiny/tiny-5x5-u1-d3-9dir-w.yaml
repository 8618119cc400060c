name: tiny-5x5-u1-d3-9dir-w
grid: {size: 5, cell_m: 100}
horizon: 12
directions: 9
uav: {count: 1}
devices: {cells: [[2, 2], [4, 2], [1, 4]], weights: [0.5, 1.25, 2.0], coverage_radius_m: 150}
