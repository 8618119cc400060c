name: fig5-9dir-u1-d10
horizon: 60
directions: 9
uav: {count: 1}
devices: {count: 10, seed: 0}
