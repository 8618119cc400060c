name: fig3-9dir-u1-d5
horizon: 60
directions: 9
uav: {count: 1}
devices: {count: 5, seed: 0}
