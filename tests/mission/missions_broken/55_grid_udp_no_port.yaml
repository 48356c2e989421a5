vehicles: {count: 3, link: "udp://127.0.0.1"}
goals: {points: [[3, 3, 1]]}
