vehicles: [{id: a}]
control: {rate_hz: 0}
goals: {points: [[1, 1, 1]]}
