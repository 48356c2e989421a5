name: broken
vehicles: [ {id: a, link: "sim://"}
goals: {points: [[1, 1, 1]]}
