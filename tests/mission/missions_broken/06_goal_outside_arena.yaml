vehicles: [{id: a}]
arena: {size: [6, 5, 2]}
goals: {points: [[9, 1, 1]]}
