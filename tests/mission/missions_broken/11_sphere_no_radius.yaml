vehicles: [{id: a}]
obstacles: [{type: sphere, center: [3, 2, 1]}]
goals: {points: [[1, 1, 1]]}
