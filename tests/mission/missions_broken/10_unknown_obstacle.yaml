vehicles: [{id: a}]
obstacles: [{type: pyramid, center: [1, 1, 1]}]
goals: {points: [[1, 1, 1]]}
