# fig6-5dir-u1-d8-r0350.yaml with 5 devices (written by benchmarks/ppo.py)
name: fig6-5dir-u1-d5-r0350
horizon: 60
directions: 5
uav:
  count: 1
devices:
  count: 5
  seed: 0
  tx_power_w: 0.00041075
