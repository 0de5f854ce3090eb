# An office floor, 14 x 10 m: a corridor (y 4-6) between two rooms to the south and three to the north.
# Two corridor cameras whose views overlap in the middle of the corridor; two robots.
name: office
prior_map: office.map.yaml
seed: 21
outline: [[0.0, 0.0], [14.0, 0.0], [14.0, 10.0], [0.0, 10.0]]
outline_height_m: 2.7
walls:
  # south side of the corridor, doors at x 2.5-3.5 and 10.5-11.5
  - points: [[0.0, 4.0], [2.5, 4.0]]
  - points: [[3.5, 4.0], [10.5, 4.0]]
  - points: [[11.5, 4.0], [14.0, 4.0]]
  - points: [[7.0, 0.0], [7.0, 4.0]]
  # north side, doors at x 2-3, 7-8 and 11.5-12.5
  - points: [[0.0, 6.0], [2.0, 6.0]]
  - points: [[3.0, 6.0], [7.0, 6.0]]
  - points: [[8.0, 6.0], [11.5, 6.0]]
  - points: [[12.5, 6.0], [14.0, 6.0]]
  - points: [[5.0, 6.0], [5.0, 10.0]]
  - points: [[10.0, 6.0], [10.0, 10.0]]
solids:
  - polygon: [[1.0, 1.0], [2.6, 1.0], [2.6, 1.8], [1.0, 1.8]]       # desk, south-west room
    height_m: 0.75
    color_bgr: [60, 90, 130]
  - polygon: [[4.0, 1.0], [5.6, 1.0], [5.6, 1.8], [4.0, 1.8]]       # desk
    height_m: 0.75
    color_bgr: [60, 90, 130]
  - polygon: [[9.0, 1.5], [11.0, 1.5], [11.0, 2.5], [9.0, 2.5]]     # meeting table, south-east room
    height_m: 0.75
    color_bgr: [50, 80, 110]
  - polygon: [[0.2, 8.8], [1.2, 8.8], [1.2, 9.8], [0.2, 9.8]]       # cabinet, north-west room
    height_m: 1.8
    color_bgr: [80, 70, 60]
  - polygon: [[5.2, 7.0], [5.6, 7.0], [5.6, 9.5], [5.2, 9.5]]       # shelves, middle room
    height_m: 2.0
    color_bgr: [90, 100, 110]
  - polygon: [[11.0, 8.0], [13.0, 8.0], [13.0, 9.0], [11.0, 9.0]]   # desk, north-east room
    height_m: 0.75
    color_bgr: [60, 90, 130]
  - polygon: [[6.3, 4.15], [6.6, 4.15], [6.6, 4.45], [6.3, 4.45]]   # a parcel in the corridor: not in the map
    height_m: 0.4
    color_bgr: [40, 120, 170]
    in_prior_map: false
  - polygon: [[3.7, 2.6], [4.1, 2.6], [4.1, 3.0], [3.7, 3.0]]       # a bin: not in the map
    height_m: 0.5
    color_bgr: [30, 30, 30]
    in_prior_map: false
floor:
  texture_seed: 5
  texture_scale_m: 0.05
  base_color_bgr: [110, 118, 120]
  contrast: 18.0
  tile_m: 0.6
lighting:
  ambient: 1.0
  flicker_amplitude: 0.02
  flicker_hz: 0.0
  drift_amplitude: 0.05
  drift_period_s: 150.0
  light_direction: [0.2, -0.3, -1.0]
  shadow_strength: 0.3
people:
  - name: walker
    path: [[0.8, 5.3], [13.2, 5.3]]
    speed_mps: 1.2
    start_s: 5.0
    pause_s: 25.0
    color_bgr: [60, 60, 160]
  - name: visitor
    path: [[3.0, 2.2], [3.0, 5.0], [7.5, 5.0], [7.5, 8.0]]
    speed_mps: 1.0
    start_s: 20.0
    pause_s: 35.0
    color_bgr: [140, 90, 40]
robots:
  - id: r1
    model: p3dx
    start: [1.5, 5.0, 0.0]
    port: 8101
    odometry_error: {left_wheel_scale: 1.004, right_wheel_scale: 0.997, track_scale: 1.012, slip_sigma: 0.01}
    color_bgr: [30, 40, 200]
  - id: r2
    model: p3dx
    start: [12.5, 2.0, 1.5708]
    port: 8102
    odometry_error: {left_wheel_scale: 0.995, right_wheel_scale: 1.003, track_scale: 0.99, slip_sigma: 0.012}
    color_bgr: [200, 60, 30]
cameras:
  - id: cam0
    width: 640
    height: 480
    fps: 15
    fx: 495.0
    fy: 497.0
    cx: 318.0
    cy: 243.5
    distortion: [-0.11, 0.015, 0.0004, 0.0002, 0.0]
    position_m: [0.2, 5.0, 3.0]
    look_at_m: [6.5, 5.0, 0.0]
    roll_rad: -0.01
  - id: cam1
    width: 640
    height: 480
    fps: 15
    fx: 505.0
    fy: 505.0
    cx: 322.0
    cy: 236.0
    distortion: [-0.09, 0.01, -0.0003, 0.0004, 0.0]
    position_m: [13.8, 5.8, 3.2]
    look_at_m: [7.5, 5.0, 0.0]
    roll_rad: 0.015
http_port: 8180
