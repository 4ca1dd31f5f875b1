# A small indoor robot (TurtleBot / Pioneer 3-DX class, LIDAR only): a 0.5 x 0.4 m body on
# a 0.33 m track, that passes 0.8 m doors. Check it with `optctl config configs/indoor_small.yaml`;
# run a building with it, e.g.
#   optctl map LOG --out building.yaml
#   optctl run --world building.yaml --map building.yaml --config configs/indoor_small.yaml \
#       --start X,Y,PSI --goal X,Y
# Keys left out keep the defaults (`optctl config` prints them all).
robot:
  footprint: [[0.25, 0.2], [-0.25, 0.2], [-0.25, -0.2], [0.25, -0.2]]  # axle in the middle
  footprint_padding_m: 0.05     # a 0.5 m wide padded body: 0.15 m each side in a 0.8 m door
                                # (0.1 m is too much once the door's edges are mapped)
  track_width_m: 0.33
  max_speed_mps: 0.7
  max_wheel_speed_mps: 0.9
  max_spin_radps: 1.5
  max_accel_mps2: 0.5
  max_decel_mps2: 0.7
  max_spin_accel_radps2: 2.0
  max_lateral_accel_mps2: 0.5
  max_following_error_m: 0.5    # corridors are narrow: fall behind by less before replanning
  lidar_mount: {x: 0.15, y: 0.0, yaw: 0.0, z: 0.3}
  camera_mount: {x: 0.15, y: 0.0, yaw: 0.0, z: 0.6, pitch: 0.5}
  sonar_mounts:                 # eight around the body's edge, the first looking ahead
    - {x: 0.250, y: 0.000, yaw: 0.0000}
    - {x: 0.177, y: 0.141, yaw: 0.7854}
    - {x: 0.000, y: 0.200, yaw: 1.5708}
    - {x: -0.177, y: 0.141, yaw: 2.3562}
    - {x: -0.250, y: 0.000, yaw: 3.1416}
    - {x: -0.177, y: -0.141, yaw: 3.9270}
    - {x: 0.000, y: -0.200, yaw: 4.7124}
    - {x: 0.177, y: -0.141, yaw: 5.4978}
sim:
  # a 360-degree LIDAR (RPLIDAR S2 class, 10 Hz): a 180-degree one leaves the ring beside
  # the robot unseen, and a body that must spin beside a wall it has only just met cannot
  # tell whether a corner's sweep is clear
  lidar: {rate_hz: 10.0, beams: 360, fov_rad: 6.283185307, range_max_m: 30.0}
planner:
  min_turn_radius_m: 0.3
  max_turn_radius_m: 0.3        # every arc at 0.3 m: a wider one enters a 0.8 m door on the
                                # diagonal, which the door's edges, once mapped, close
drivers:
  gps: none                     # indoors: no fix; the pose estimator matches LIDAR scans
  camera: none                  # LIDAR only: no simulated camera, no vision mapper
  sonar: none                   # a sonar ring paints its wide cones across a 0.8 m door: with
                                # one, a door trip takes 2.6 x the optimum instead of 1.02 x
