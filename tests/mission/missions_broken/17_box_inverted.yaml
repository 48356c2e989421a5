vehicles: [{id: a}]
obstacles: [{type: box, min: [2, 2, 0], max: [1, 3, 1]}]
goals: {points: [[1, 1, 1]]}
