name: fig5-9dir-u1-d08
horizon: 60
directions: 9
uav: {count: 1}
devices: {count: 8, seed: 0}
