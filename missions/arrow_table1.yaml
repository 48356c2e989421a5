# The paper's experiment (Section IV.C): 7 vehicles at rest in one corner of a 6 x 5 x 2 m room,
# three goals in the other corners visited in random order (from the seed), a large sphere in
# the middle. Gains are exactly Table 1's, with the paper's single saturation of Eq. (7): the
# reference set. It completes but dips below 0.2 m (README); missions/arrow.yaml is the tuned set.
name: arrow_table1
vehicles:
  - {id: uav1, link: "sim://", system_id: 1, start: [0.5, 0.5, 0.0]}
  - {id: uav2, link: "sim://", system_id: 2, start: [1.1, 0.5, 0.0]}
  - {id: uav3, link: "sim://", system_id: 3, start: [1.7, 0.5, 0.0]}
  - {id: uav4, link: "sim://", system_id: 4, start: [0.5, 1.1, 0.0]}
  - {id: uav5, link: "sim://", system_id: 5, start: [1.1, 1.1, 0.0]}
  - {id: uav6, link: "sim://", system_id: 6, start: [1.7, 1.1, 0.0]}
  - {id: uav7, link: "sim://", system_id: 7, start: [0.5, 1.7, 0.0]}
formation:
  shape: arrow
  spacing: 0.6        # d, m (Table 1)
  altitude: 1.0       # m
gains:                # Table 1
  k_a: 0.2
  k: 1
  delta: 0.002
  c: 0.2
  k_r: 0.02
  k_g: 0.1
  d0: 1.0
  v_max: 0.5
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
