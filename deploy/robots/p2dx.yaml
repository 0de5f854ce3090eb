# Pioneer p2dx parameters, from ARIA params/p2dx.p (shared/reference/arcos-protocol.md §8).
# Conversion factors are ARCOS native units; everything else SI (m, rad, s).
# Not in the .p files: wheel_base_m = 2 / DiffConvFactor (357 mm); height_m is the P3-DX top plate (approximate).
# cruise_* and *_accel_* are what we drive with (ARIA/MobileSim firmware defaults: 300 mm/s2, 100 deg/s2).
name: p2dx
robot_class: Pioneer
subclass: p2dx
angle_conv_rad_per_unit: 0.001534
dist_conv_mm_per_unit: 0.84
vel_conv: 1.0
range_conv_mm_per_unit: 0.268
diff_conv: 0.0056
vel2_divisor_mm_s: 20.0
radius_m: 0.25
width_m: 0.425
length_m: 0.511
length_front_m: 0.21
length_rear_m: 0.301
height_m: 0.237
wheel_base_m: 0.357
max_vel_mps: 2.2
max_rot_vel_radps: 8.726646
cruise_vel_mps: 0.4
cruise_rot_vel_radps: 1.047198
trans_accel_mps2: 0.3
trans_decel_mps2: 0.3
rot_accel_radps2: 1.745329
rot_decel_radps2: 1.745329
sonar_max_range_m: 4.335
sonar_min_range_m: 0.1
sonar_cone_rad: 0.436332
sonars:
- index: 0
  x_m: 0.069
  y_m: 0.136
  heading_rad: 1.570796
- index: 1
  x_m: 0.114
  y_m: 0.119
  heading_rad: 0.872665
- index: 2
  x_m: 0.148
  y_m: 0.078
  heading_rad: 0.523599
- index: 3
  x_m: 0.166
  y_m: 0.027
  heading_rad: 0.174533
- index: 4
  x_m: 0.166
  y_m: -0.027
  heading_rad: -0.174533
- index: 5
  x_m: 0.148
  y_m: -0.078
  heading_rad: -0.523599
- index: 6
  x_m: 0.114
  y_m: -0.119
  heading_rad: -0.872665
- index: 7
  x_m: 0.069
  y_m: -0.136
  heading_rad: -1.570796
- index: 8
  x_m: -0.157
  y_m: -0.136
  heading_rad: -1.570796
- index: 9
  x_m: -0.203
  y_m: -0.119
  heading_rad: -2.268928
- index: 10
  x_m: -0.237
  y_m: -0.078
  heading_rad: -2.617994
- index: 11
  x_m: -0.255
  y_m: -0.027
  heading_rad: -2.96706
- index: 12
  x_m: -0.255
  y_m: 0.027
  heading_rad: 2.96706
- index: 13
  x_m: -0.237
  y_m: 0.078
  heading_rad: 2.617994
- index: 14
  x_m: -0.203
  y_m: 0.119
  heading_rad: 2.268928
- index: 15
  x_m: -0.157
  y_m: 0.136
  heading_rad: 1.570796
