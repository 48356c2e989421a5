vehicles: [{id: a}]
formation: {shape: hexagon}
goals: {points: [[1, 1, 1]]}
