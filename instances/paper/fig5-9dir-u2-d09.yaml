name: fig5-9dir-u2-d09
horizon: 60
directions: 9
uav: {count: 2}
devices: {count: 9, seed: 0}
