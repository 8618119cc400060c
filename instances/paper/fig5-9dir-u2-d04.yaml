name: fig5-9dir-u2-d04
horizon: 60
directions: 9
uav: {count: 2}
devices: {count: 4, seed: 0}
