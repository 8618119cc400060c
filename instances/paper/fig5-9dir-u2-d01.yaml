name: fig5-9dir-u2-d01
horizon: 60
directions: 9
uav: {count: 2}
devices: {count: 1, seed: 0}
