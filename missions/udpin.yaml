# Four PX4-like vehicles on MAVLink over UDP, as real ones on a network (or PX4 SITL) would be:
# vehicle i sends from UDP 14580 + i to the service on 14540 + i, MAV_SYS_ID i + 1 (PX4 SITL's
# ports). Nothing here is simulated by the service itself; in three terminals (README, "Three
# terminals"):
#   .venv/bin/gcs sim --mission missions/udpin.yaml     # the vehicles, as a process of their own
#   .venv/bin/gcs start --mission missions/udpin.yaml   # the service, on udpin:// links
#   .venv/bin/gcs watch                                 # a bus subscriber: the live table
# `gcs start --mission missions/udpin.yaml --sim` flies it on stand-ins the service starts itself.
name: udpin
vehicles:
  - {id: px1, link: "udpin://127.0.0.1:14540", system_id: 1, start: [0.8, 0.8, 0.0]}
  - {id: px2, link: "udpin://127.0.0.1:14541", system_id: 2, start: [1.4, 0.8, 0.0]}
  - {id: px3, link: "udpin://127.0.0.1:14542", system_id: 3, start: [0.8, 1.4, 0.0]}
  - {id: px4, link: "udpin://127.0.0.1:14543", system_id: 4, start: [1.4, 1.4, 0.0]}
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
timeouts: {connect_s: 30, vehicle_lost_s: 1.0, takeoff_s: 20, land_s: 20}
