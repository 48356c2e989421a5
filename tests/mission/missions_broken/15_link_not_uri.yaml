vehicles: [{id: a, link: "14540"}]
goals: {points: [[1, 1, 1]]}
