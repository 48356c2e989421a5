vehicles: {count: 4, link: "upd://127.0.0.1:14540"}
goals: {points: [[1, 1, 1]]}
