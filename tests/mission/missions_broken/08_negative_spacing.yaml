vehicles: [{id: a}]
formation: {spacing: -0.6}
goals: {points: [[1, 1, 1]]}
