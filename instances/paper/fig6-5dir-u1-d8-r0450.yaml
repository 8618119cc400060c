name: fig6-5dir-u1-d8-r0450
horizon: 60
directions: 5
uav: {count: 1}
devices: {count: 8, seed: 0, tx_power_w: 0.00065875}
