# The loss-tolerance missions (tests/links/test_loss_tolerance.py): 3 vehicles, one goal, flown
# on simulated PX4-like vehicles through the impairment proxy (sim/impair.py). The links are
# placeholders: the tests point each vehicle at a port of their own, behind the proxy.
name: lossy3
vehicles:
  - {id: a, link: "udpin://127.0.0.1:14540", system_id: 1, start: [0.8, 0.8, 0.0]}
  - {id: b, link: "udpin://127.0.0.1:14541", system_id: 2, start: [1.4, 0.8, 0.0]}
  - {id: c, link: "udpin://127.0.0.1:14542", system_id: 3, start: [0.8, 1.4, 0.0]}
formation: {shape: arrow, spacing: 0.6, altitude: 0.8}
gains: {delta: 0.004, safety_priority: true}
arena: {size: [6.0, 5.0, 2.0], wall_influence: 0.4}
goals:
  points: [[2.6, 2.0, 0.8]]
  order: sequence
  tolerance: 0.3
  timeout_s: 60
control: {rate_hz: 20}
timeouts: {connect_s: 20, vehicle_lost_s: 1.0, takeoff_s: 30, land_s: 30}
