name: fig2-5dir-u1-d5
horizon: 60
directions: 5
uav: {count: 1}
devices: {count: 5, seed: 0}
