vehicles: [{id: a}]
control: {allocation: greedy}
goals: {points: [[1, 1, 1]]}
