name: fig5-9dir-u1-d03
horizon: 60
directions: 9
uav: {count: 1}
devices: {count: 3, seed: 0}
