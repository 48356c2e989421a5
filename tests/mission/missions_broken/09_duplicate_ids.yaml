vehicles: [{id: a}, {id: b}, {id: a}]
goals: {points: [[1, 1, 1]]}
