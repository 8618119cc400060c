name: fig5-9dir-u2-d08
horizon: 60
directions: 9
uav: {count: 2}
devices: {count: 8, seed: 0}
