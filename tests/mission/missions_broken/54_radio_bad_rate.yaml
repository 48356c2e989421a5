vehicles: [{id: cf1, link: "radio://0/80/3M/E7E7E7E701"}]
goals: {points: [[1, 1, 1]]}
