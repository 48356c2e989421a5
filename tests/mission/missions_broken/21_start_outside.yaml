vehicles: [{id: a, start: [-1, 0, 0]}]
goals: {points: [[1, 1, 1]]}
