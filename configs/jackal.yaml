# The BARN Challenge's robot (Clearpath Jackal): the challenge's costmap footprint
# 0.42 x 0.33 m with 0.1 m padding, 2 m/s, a 270-degree 1081-beam laser at 40 Hz (Hokuyo
# UST-10), no GPS. Check it with `optctl config configs/jackal.yaml`; `python -m
# benchmarks.bench_barn` runs the BARN worlds with it.
robot:
  footprint: [[0.21, 0.165], [-0.21, 0.165], [-0.21, -0.165], [0.21, -0.165]]  # axle in the middle
  footprint_padding_m: 0.1
  track_width_m: 0.376          # jackal_description's wheel separation
  max_speed_mps: 2.0
  max_wheel_speed_mps: 2.0
  max_spin_radps: 2.0
  max_accel_mps2: 2.0
  max_decel_mps2: 3.0
  max_jerk_mps3: 10.0
  max_spin_accel_radps2: 4.0
  max_lateral_accel_mps2: 2.0
  max_following_error_m: 0.5
  lidar_mount: {x: 0.12, y: 0.0, yaw: 0.0, z: 0.3}
  sonar_mounts: []
sim:
  lidar: {rate_hz: 40.0, beams: 1081, fov_rad: 4.71238898, range_max_m: 30.0}
drivers:
  gps: none
  sonar: none
  camera: none                  # the challenge's Jackal has none: no simulated camera
lidar_mapper:
  # BARN's gaps leave the padded body 0.1 m a side: a 0.05 m cell would take half of it;
  # the grid starts 20 m wide (it grows to hold the goal) to keep its 0.025 m cells few
  grid: {resolution_m: 0.025, initial_size_m: 20.0}
planner:
  lattice_resolution_m: 0.025
  min_turn_radius_m: 0.1        # it turns on the spot: an arc of any radius beats a stop
