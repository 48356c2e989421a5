vehicles: [{id: a, link: "udpin://0.0.0.0:14540?signin=a.key", system_id: 1}]
goals: {points: [[1, 1, 1]]}
