vehicles: [{id: a}]
goals: {points: [[1, 1, 1]]}
telemetry_faults: {latency_s: fast}
