# A real robot: LD06 LIDAR, a u-blox (or any NMEA-0183) GPS receiver, a RoboClaw base.
# Check it with `optctl config configs/hardware_example.yaml`; run it with
# `optctl run --config configs/hardware_example.yaml`. Keys left out keep the defaults
# (`optctl config` prints them all). Use /dev/serial/by-id/... names: they survive replugging.
robot:
  track_width_m: 0.565          # wheel centre to wheel centre
  max_speed_mps: 0.8
  max_spin_radps: 1.0
  max_wheel_speed_mps: 1.0
  lidar_mount: {x: 0.45, y: 0.0, yaw: 0.0, z: 0.4}
  gps_mount: {x: 0.0, y: 0.0, z: 1.0}

drivers:
  lidar: hardware
  gps: hardware
  odometry: hardware            # the base: cmd_vel -> RoboClaw, encoders -> odom_raw
  sonar: none
  camera: none
  lidar_model: LDROBOT-LD06     # or LDROBOT-LD19, -LD14P, -STL19P, RPLIDAR-A1, RPLIDAR-C1
  lidar_port: /dev/serial/by-id/usb-Silicon_Labs_CP2102_USB_to_UART_Bridge-if00-port0
  lidar_baud: 0                 # 0: the model's own baud rate (LD06: 230400)
  lidar_range_min_m: 0.02
  lidar_range_max_m: 12.0
  lidar_beams: 360
  gps_port: /dev/serial/by-id/usb-u-blox_AG_-_www.u-blox.com_u-blox_GNSS_receiver-if00
  gps_baud: 9600
  gps_uere_m: 3.0               # position variance = (HDOP * UERE)^2
  base_port: /dev/serial/by-id/usb-03eb_USB_Roboclaw_2x15A-if00
  base_baud: 38400
  base_address: 128             # 0x80, the RoboClaw's packet-serial address
  base_counts_per_m: 4244.1     # e.g. 2000 counts per turn of a 150 mm wheel
  base_rate_hz: 50.0
  deadman_s: 0.25               # no cmd_vel for this long: wheels stop
  read_timeout_s: 0.05
  reconnect_interval_s: 1.0
