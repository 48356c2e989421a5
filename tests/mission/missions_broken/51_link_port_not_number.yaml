vehicles: [{id: a, link: "udpin://0.0.0.0:1454O", system_id: 1}]
goals: {points: [[1, 1, 1]]}
