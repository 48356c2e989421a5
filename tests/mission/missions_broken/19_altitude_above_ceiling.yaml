vehicles: [{id: a}]
formation: {altitude: 3.0}
arena: {size: [6, 5, 2]}
goals: {points: [[1, 1, 1]]}
