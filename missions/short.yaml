# A short mission for integration tests and a quick look: 4 simulated vehicles, a cylinder,
# two goals. `gcs start --mission missions/short.yaml` flies it in about half a minute.
name: short
vehicles:
  - {id: a, link: "sim://", start: [0.8, 0.8, 0.0]}
  - {id: b, link: "sim://", start: [1.4, 0.8, 0.0]}
  - {id: c, link: "sim://", start: [0.8, 1.4, 0.0]}
  - {id: d, link: "sim://", start: [1.4, 1.4, 0.0]}
formation: {shape: arrow, spacing: 0.6, altitude: 1.0}
gains: {delta: 0.004, safety_priority: true}
arena: {size: [6.0, 5.0, 2.0], wall_influence: 0.4}
obstacles:
  - {type: cylinder, center: [3.0, 1.6], radius: 0.3, z_min: 0.0, z_max: 2.0}
goals:
  points: [[4.6, 1.6, 1.0], [4.6, 3.6, 1.0]]
  order: sequence
  tolerance: 0.3
  timeout_s: 60
control: {rate_hz: 20}
timeouts: {connect_s: 20, vehicle_lost_s: 1.0, takeoff_s: 20, land_s: 20}
