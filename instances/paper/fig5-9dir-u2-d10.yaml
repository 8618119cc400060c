name: fig5-9dir-u2-d10
horizon: 60
directions: 9
uav: {count: 2}
devices: {count: 10, seed: 0}
