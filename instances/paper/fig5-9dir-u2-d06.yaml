name: fig5-9dir-u2-d06
horizon: 60
directions: 9
uav: {count: 2}
devices: {count: 6, seed: 0}
