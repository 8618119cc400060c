name: fig5-9dir-u2-d03
horizon: 60
directions: 9
uav: {count: 2}
devices: {count: 3, seed: 0}
