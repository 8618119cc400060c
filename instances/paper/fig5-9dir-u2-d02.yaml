name: fig5-9dir-u2-d02
horizon: 60
directions: 9
uav: {count: 2}
devices: {count: 2, seed: 0}
