vehicles: []
goals: {points: [[1, 1, 1]]}
