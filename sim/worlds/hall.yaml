# A hall, 12 x 8 m, two rows of identical pillars: nearly symmetric (only a small niche in the east wall
# and a bench near the west wall break the symmetry), to stress global localization.
name: hall
prior_map: hall.map.yaml
seed: 31
outline: [[0.0, 0.0], [12.0, 0.0], [12.0, 3.5], [12.4, 3.5], [12.4, 4.3], [12.0, 4.3], [12.0, 8.0], [0.0, 8.0]]
outline_height_m: 3.0
solids:
  - polygon: [[2.75, 2.25], [3.25, 2.25], [3.25, 2.75], [2.75, 2.75]]
    height_m: 3.0
    color_bgr: [170, 170, 170]
  - polygon: [[5.75, 2.25], [6.25, 2.25], [6.25, 2.75], [5.75, 2.75]]
    height_m: 3.0
    color_bgr: [170, 170, 170]
  - polygon: [[8.75, 2.25], [9.25, 2.25], [9.25, 2.75], [8.75, 2.75]]
    height_m: 3.0
    color_bgr: [170, 170, 170]
  - polygon: [[2.75, 5.25], [3.25, 5.25], [3.25, 5.75], [2.75, 5.75]]
    height_m: 3.0
    color_bgr: [170, 170, 170]
  - polygon: [[5.75, 5.25], [6.25, 5.25], [6.25, 5.75], [5.75, 5.75]]
    height_m: 3.0
    color_bgr: [170, 170, 170]
  - polygon: [[8.75, 5.25], [9.25, 5.25], [9.25, 5.75], [8.75, 5.75]]
    height_m: 3.0
    color_bgr: [170, 170, 170]
  - polygon: [[0.0, 6.2], [0.45, 6.2], [0.45, 7.6], [0.0, 7.6]]     # bench against the west wall
    height_m: 0.45
    color_bgr: [50, 80, 110]
  - polygon: [[7.3, 0.9], [7.6, 0.9], [7.6, 1.2], [7.3, 1.2]]       # a crate: not in the map
    height_m: 0.4
    color_bgr: [40, 120, 170]
    in_prior_map: false
floor:
  texture_seed: 7
  texture_scale_m: 0.06
  base_color_bgr: [125, 125, 128]
  contrast: 20.0
  tile_m: 1.0
lighting:
  ambient: 1.0
  flicker_amplitude: 0.03
  flicker_hz: 0.0
  drift_amplitude: 0.08
  drift_period_s: 120.0
  light_direction: [-0.3, 0.2, -1.0]
  shadow_strength: 0.35
people:
  - name: crosser
    path: [[1.0, 4.0], [11.0, 4.0], [11.0, 7.0], [1.0, 7.0]]
    speed_mps: 1.0
    start_s: 10.0
    pause_s: 30.0
    loop: true
    color_bgr: [60, 60, 160]
robots:
  - id: r1
    model: p3dx
    start: [1.5, 4.0, 0.0]
    port: 8101
    odometry_error: {left_wheel_scale: 1.005, right_wheel_scale: 0.997, track_scale: 1.01, slip_sigma: 0.01}
    color_bgr: [30, 40, 200]
cameras:
  - id: cam0
    width: 640
    height: 480
    fps: 15
    fx: 480.0
    fy: 482.0
    cx: 321.0
    cy: 241.0
    distortion: [-0.1, 0.011, 0.0, 0.0, 0.0]
    position_m: [0.2, 0.2, 3.4]
    look_at_m: [6.5, 4.5, 0.0]
    roll_rad: 0.0
http_port: 8180
