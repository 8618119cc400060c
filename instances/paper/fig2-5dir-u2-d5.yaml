name: fig2-5dir-u2-d5
horizon: 60
directions: 5
uav: {count: 2}
devices: {count: 5, seed: 0}
