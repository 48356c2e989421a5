vehicles: [{id: a}]
goals: {points: [[1, 1, 1]]}
telemetry_faults: {rate_hz: 0}
