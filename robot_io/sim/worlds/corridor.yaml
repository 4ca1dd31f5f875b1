# A straight corridor 2 m wide and 20 m long, closed at both ends (walls 0.1 m thick;
# inner faces at y = 0 and y = 2, ends at x = 0 and x = 20).
name: corridor
walls:
  - {start: [-0.05, -0.05], end: [20.05, -0.05], thickness_m: 0.1}
  - {start: [-0.05, 2.05], end: [20.05, 2.05], thickness_m: 0.1}
  - {start: [-0.05, -0.05], end: [-0.05, 2.05], thickness_m: 0.1}
  - {start: [20.05, -0.05], end: [20.05, 2.05], thickness_m: 0.1}
start: {x: 1.0, y: 1.0, psi: 0.0}
goals:
  - {x: 19.0, y: 1.0, psi: 0.0}
