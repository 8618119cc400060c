name: fig5-9dir-u1-d06
horizon: 60
directions: 9
uav: {count: 1}
devices: {count: 6, seed: 0}
