name: fig3-9dir-u2-d5
horizon: 60
directions: 9
uav: {count: 2}
devices: {count: 5, seed: 0}
