# Two 6 x 8 m rooms joined by a 1.2 m wide door in the dividing wall at x = 6.
name: room
walls:
  - {start: [0.0, 0.0], end: [12.0, 0.0], thickness_m: 0.1}
  - {start: [12.0, 0.0], end: [12.0, 8.0], thickness_m: 0.1}
  - {start: [12.0, 8.0], end: [0.0, 8.0], thickness_m: 0.1}
  - {start: [0.0, 8.0], end: [0.0, 0.0], thickness_m: 0.1}
  - {start: [6.0, 0.0], end: [6.0, 3.4], thickness_m: 0.1}
  - {start: [6.0, 4.6], end: [6.0, 8.0], thickness_m: 0.1}
boxes:
  - {x: 2.5, y: 6.5, size: [1.2, 0.8], yaw: 0.0}
  - {x: 9.5, y: 1.5, size: [1.0, 1.0], yaw: 0.4}
start: {x: 1.5, y: 2.0, psi: 0.0}
goals:
  - {x: 10.0, y: 6.0}
