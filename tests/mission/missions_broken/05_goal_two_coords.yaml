vehicles: [{id: a}]
goals: {points: [[1, 2]]}
