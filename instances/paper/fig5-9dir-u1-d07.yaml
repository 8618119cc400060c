name: fig5-9dir-u1-d07
horizon: 60
directions: 9
uav: {count: 1}
devices: {count: 7, seed: 0}
