vehicles: [{id: a}]
goals: {points: [[1, 1, 1]]}
estimator: {posiiton_sigma_m: 0.02}
