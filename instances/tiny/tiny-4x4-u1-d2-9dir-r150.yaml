name: tiny-4x4-u1-d2-9dir-r150
grid: {size: 4, cell_m: 100}
horizon: 10
directions: 9
uav: {count: 1}
devices: {cells: [[1, 2], [3, 1]], coverage_radius_m: 150}
