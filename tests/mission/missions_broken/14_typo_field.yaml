vehicles: [{id: a}]
formaton: {shape: arrow}
goals: {points: [[1, 1, 1]]}
