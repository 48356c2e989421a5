# The paper's experiment with its own hardware: seven Crazyflies on one Crazyradio (channel 80,
# 2M, addresses E7E7E7E701..07), in a 6 x 5 x 2 m room with a sphere in the middle, three goals in
# the other corners in random order. Same gains as missions/arrow.yaml.
#   gcs start --mission missions/crazyflie_arrow.yaml          # real Crazyflies (a Crazyradio)
#   gcs start --mission missions/crazyflie_arrow.yaml --sim    # simulated Crazyflies over UDP
name: crazyflie_arrow
vehicles:
  - {id: cf1, link: "radio://0/80/2M/E7E7E7E701", start: [0.5, 0.5, 0.0]}
  - {id: cf2, link: "radio://0/80/2M/E7E7E7E702", start: [1.1, 0.5, 0.0]}
  - {id: cf3, link: "radio://0/80/2M/E7E7E7E703", start: [1.7, 0.5, 0.0]}
  - {id: cf4, link: "radio://0/80/2M/E7E7E7E704", start: [0.5, 1.1, 0.0]}
  - {id: cf5, link: "radio://0/80/2M/E7E7E7E705", start: [1.1, 1.1, 0.0]}
  - {id: cf6, link: "radio://0/80/2M/E7E7E7E706", start: [1.7, 1.1, 0.0]}
  - {id: cf7, link: "radio://0/80/2M/E7E7E7E707", start: [0.5, 1.7, 0.0]}
formation:
  shape: arrow
  spacing: 0.6        # d, m (Table 1)
  altitude: 1.0       # m
gains:                # Table 1, tuned (see the header)
  k_a: 0.2
  k: 1
  delta: 0.004        # Table 1: 0.002
  c: 0.2
  k_r: 0.02
  k_g: 0.1
  d0: 1.0
  v_max: 0.5
  safety_priority: true   # not in the paper: see gcs/controller.py Gains
arena:
  size: [6.0, 5.0, 2.0]
  origin: [0.0, 0.0, 0.0]
  wall_influence: 0.4
obstacles:
  - {type: sphere, center: [3.0, 2.5, 1.0], radius: 0.5}
goals:
  points:
    - [4.8, 1.2, 1.0]
    - [4.8, 3.8, 1.0]
    - [1.2, 3.8, 1.0]
  order: random
  seed: 5           # diagonal first (past the sphere), then a side, then the other diagonal
  tolerance: 0.3
  timeout_s: 90
control:
  rate_hz: 20
  allocation: lap
timeouts:
  connect_s: 30
  vehicle_lost_s: 1.0
