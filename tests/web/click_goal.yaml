# The web view's browser test: 4 simulated vehicles with a long first leg (about 5 m at
# 0.5 m/s), so that the test can click a goal on the page while the swarm is still on its way.
name: webclick
vehicles:
  - {id: w1, link: "sim://", start: [0.8, 0.8, 0.0]}
  - {id: w2, link: "sim://", start: [1.4, 0.8, 0.0]}
  - {id: w3, link: "sim://", start: [0.8, 1.4, 0.0]}
  - {id: w4, link: "sim://", start: [1.4, 1.4, 0.0]}
formation: {shape: arrow, spacing: 0.6, altitude: 1.0}
gains: {delta: 0.004, safety_priority: true}
arena: {size: [6.0, 5.0, 2.0], wall_influence: 0.4}
obstacles:
  - {type: cylinder, center: [4.2, 1.4], radius: 0.3, z_min: 0.0, z_max: 2.0}
goals:
  points: [[5.0, 4.0, 1.0]]
  order: sequence
  tolerance: 0.3
  timeout_s: 90
control: {rate_hz: 20}
timeouts: {connect_s: 20, vehicle_lost_s: 1.0, takeoff_s: 20, land_s: 20}
