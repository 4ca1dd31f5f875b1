# A 16 x 12 m yard of boxes and barrels, with a barrel that crosses the middle from
# t = 5 s to 15 s and a box that appears in the east at t = 20 s.
name: clutter
bounds: [0.0, 0.0, 16.0, 12.0]
walls:
  - {start: [0.0, 0.0], end: [16.0, 0.0], thickness_m: 0.2}
  - {start: [16.0, 0.0], end: [16.0, 12.0], thickness_m: 0.2}
  - {start: [16.0, 12.0], end: [0.0, 12.0], thickness_m: 0.2}
  - {start: [0.0, 12.0], end: [0.0, 0.0], thickness_m: 0.2}
boxes:
  - {x: 4.0, y: 3.0, size: [1.5, 1.0], yaw: 0.3}
  - {x: 8.0, y: 8.5, size: [2.0, 0.6], yaw: -0.5}
  - {x: 12.0, y: 3.5, size: [1.0, 1.0]}
circles:
  - {x: 3.5, y: 8.0}
  - {x: 6.5, y: 5.5, color: white}
  - {x: 10.0, y: 5.0}
  - {x: 11.0, y: 9.5, color: white}
  - {x: 13.5, y: 7.0}
dynamic:
  - {shape: circle, x: 8.0, y: 1.5, velocity: [0.0, 0.6], move_start_s: 5.0, move_end_s: 15.0}
  - {shape: box, x: 14.0, y: 5.0, size: [0.8, 0.8], appear_s: 20.0}
start: {x: 1.5, y: 1.5, psi: 0.0}
goals:
  - {x: 14.5, y: 10.5}
  - {x: 2.0, y: 10.5}
