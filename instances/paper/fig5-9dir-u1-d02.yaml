name: fig5-9dir-u1-d02
horizon: 60
directions: 9
uav: {count: 1}
devices: {count: 2, seed: 0}
