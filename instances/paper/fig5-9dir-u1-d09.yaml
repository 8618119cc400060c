name: fig5-9dir-u1-d09
horizon: 60
directions: 9
uav: {count: 1}
devices: {count: 9, seed: 0}
