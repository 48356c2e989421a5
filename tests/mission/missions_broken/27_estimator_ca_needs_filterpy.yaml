vehicles: [{id: a}]
goals: {points: [[1, 1, 1]]}
estimator: {model: ca}
