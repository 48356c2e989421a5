vehicles: [{id: a, link: "tcp://127.0.0.1", system_id: 1}]
goals: {points: [[1, 1, 1]]}
