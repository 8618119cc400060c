name: fig5-9dir-u1-d04
horizon: 60
directions: 9
uav: {count: 1}
devices: {count: 4, seed: 0}
