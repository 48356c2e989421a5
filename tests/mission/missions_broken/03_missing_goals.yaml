vehicles: [{id: a}]
