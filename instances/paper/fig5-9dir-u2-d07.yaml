name: fig5-9dir-u2-d07
horizon: 60
directions: 9
uav: {count: 2}
devices: {count: 7, seed: 0}
