# The research system's arena: about 6 x 5 m, one camera high in the south-west corner.
# A partition in the north-east hides that corner from the camera; the small box near the start is clutter
# the prior map does not show. One person walks through now and then.
name: paper
prior_map: paper.map.yaml
seed: 11
outline: [[0.0, 0.0], [6.0, 0.0], [6.0, 5.0], [0.0, 5.0]]
outline_height_m: 2.4
walls:
  - points: [[5.2, 3.5], [4.6, 3.5], [4.6, 5.0]]   # L-shaped partition hiding the north-east corner
    height_m: 2.0
    thickness_m: 0.08
    color_bgr: [175, 180, 185]
solids:
  - polygon: [[2.0, 3.3], [3.2, 3.3], [3.2, 3.9], [2.0, 3.9]]   # table
    height_m: 0.75
    color_bgr: [60, 90, 130]
  - polygon: [[4.0, 1.5], [4.4, 1.5], [4.4, 1.9], [4.0, 1.9]]   # pillar
    height_m: 2.4
    color_bgr: [170, 170, 170]
  - polygon: [[5.4, 0.0], [6.0, 0.0], [6.0, 1.0], [5.4, 1.0]]   # cabinet against the east wall
    height_m: 1.4
    color_bgr: [80, 70, 60]
  - polygon: [[1.6, 2.0], [1.9, 2.0], [1.9, 2.3], [1.6, 2.3]]   # a box left on the floor: not in the map
    height_m: 0.35
    color_bgr: [40, 120, 170]
    in_prior_map: false
floor:
  texture_seed: 3
  texture_scale_m: 0.04
  base_color_bgr: [118, 126, 132]
  contrast: 22.0
  tile_m: 0.5
  bumps:
    - {x_m: 3.4, y_m: 1.2, height_m: 0.015, sigma_m: 0.4}
lighting:
  ambient: 1.0
  flicker_amplitude: 0.02
  flicker_hz: 0.0
  drift_amplitude: 0.06
  drift_period_s: 90.0
  light_direction: [0.35, 0.25, -1.0]
  shadow_strength: 0.35
people:
  - name: visitor
    path: [[0.4, 4.6], [1.5, 2.8], [3.6, 2.5], [5.0, 2.5], [5.6, 1.6]]
    speed_mps: 1.0
    start_s: 8.0
    pause_s: 40.0
    color_bgr: [70, 50, 150]
robots:
  - id: r1
    model: p3dx
    start: [1.4, 1.3, 0.0]   # fully in the camera's view
    port: 8101
    odometry_error: {left_wheel_scale: 1.006, right_wheel_scale: 0.996, track_scale: 1.015, slip_sigma: 0.01}
    color_bgr: [30, 40, 200]
cameras:
  - id: cam0
    width: 640
    height: 480
    fps: 15
    fx: 480.0
    fy: 481.0
    cx: 322.5
    cy: 238.0
    distortion: [-0.1, 0.012, 0.0005, -0.0003, 0.0]
    position_m: [0.15, 0.15, 3.4]
    look_at_m: [2.6, 2.3, 0.0]
    roll_rad: 0.01
    noise_sigma: 2.0
    jpeg_quality: 85
http_port: 8180
