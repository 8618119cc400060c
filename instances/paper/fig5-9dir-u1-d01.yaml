name: fig5-9dir-u1-d01
horizon: 60
directions: 9
uav: {count: 1}
devices: {count: 1, seed: 0}
