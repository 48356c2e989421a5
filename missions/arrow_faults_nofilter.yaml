# missions/arrow_faults.yaml with the estimator off: the planner steers on the newest raw
# sample (late, noisy, with outliers). For comparison (docs/estimator.md).
name: arrow_faults_nofilter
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
telemetry_faults:     # what the planner sees in gcs simulate: a bad link (issue 5)
  rate_hz: 50
  seed: 1
  position_sigma_m: 0.01
  dropout_probability: 0.1
  outlier_probability: 0.01
  outlier_magnitude_m: 0.5
  latency_s: 0.06
estimator:
  enabled: false
