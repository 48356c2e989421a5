vehicles: [{id: a}]
gains: {k_a: fast}
goals: {points: [[1, 1, 1]]}
