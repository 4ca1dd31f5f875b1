# The built-in default world: an IGVC-like course, 30 x 20 m of grass.
# Two white boundary lines (ground paint: cameras see them, LIDAR does not), a fence
# wall, 14 orange/white barrels (r 0.3 m, 1 m tall) with at least 1.2 m between any two
# solid things, a start pose and four goals, all reachable by a 1.0 x 0.6 m robot.
name: igvc
bounds: [0.0, 0.0, 30.0, 20.0]
lines:
  - {points: [[0.5, 1.5], [10.0, 1.2], [20.0, 2.0], [29.5, 1.6]], width_m: 0.08}
  - {points: [[0.5, 18.5], [12.0, 18.8], [22.0, 18.2], [29.5, 18.6]], width_m: 0.08}
walls:
  - {start: [15.0, 11.0], end: [15.0, 17.0], thickness_m: 0.2, height_m: 1.0}
circles:
  - {x: 3.0, y: 6.0, color: white}
  - {x: 6.0, y: 9.0}
  - {x: 6.0, y: 12.0, color: white}
  - {x: 8.0, y: 4.5}
  - {x: 9.0, y: 15.0}
  - {x: 11.0, y: 10.0}
  - {x: 12.5, y: 4.0, color: white}
  - {x: 17.0, y: 8.0}
  - {x: 18.0, y: 4.0}
  - {x: 19.0, y: 12.5, color: white}
  - {x: 21.0, y: 7.0}
  - {x: 24.0, y: 10.0}
  - {x: 25.0, y: 15.5, color: white}
  - {x: 26.0, y: 3.5}
start: {x: 2.0, y: 10.0, psi: 0.0}
goals:
  - {x: 10.0, y: 7.0}
  - {x: 22.0, y: 14.0}
  - {x: 28.0, y: 6.5}
  - {x: 27.0, y: 16.5, psi: 1.5708}
