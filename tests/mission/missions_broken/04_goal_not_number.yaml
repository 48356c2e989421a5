vehicles: [{id: a}]
goals: {points: [[1, abc, 1]]}
