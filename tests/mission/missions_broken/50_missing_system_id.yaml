vehicles: [{id: a, link: "udpin://0.0.0.0:14540"}]
goals: {points: [[1, 1, 1]]}
