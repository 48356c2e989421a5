vehicles: [{id: a}]
goals: {points: [[1, 1, 1]]}
estimator: {gate_probability: 1.5}
