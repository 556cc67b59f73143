# The paper's cell: Indy7, 0.6 x 1.0 x 0.6 m workspace at 0.05 m (12 x 20 x 12),
# one D435-like camera beside the table, tool ranges covering a two-finger gripper.
# Units: metres, radians (fields ending in _deg are degrees), seconds, Hz.
name: Indy7 paper cell
robot:
  model: indy7
  base:
    xyz: [0.0, 0.0, 0.0]
    rpy: [0.0, 0.0, 0.0]
  home: [0.0, 0.0, -1.5708, 0.0, -1.5708, 0.0]
  ee_frame: flange
  limit_overrides: []
workspace:
  pose:
    xyz: [0.5, 0.0, 0.3]
    rpy: [0.0, 0.0, 0.0]
  size: [0.6, 1.0, 0.6]
  resolution: 0.05
cameras:
- name: d435_side
  pose:
    xyz: [0.5, -1.05, 0.65]
    rpy: [-1.9757, -0.0, -0.0]
  fov_deg: [87.0, 58.0]
  intrinsics: null
  resolution: [640, 480]
  range_m: [0.3, 3.0]
  noise_base_m: 0.001
  noise_quadratic: 0.002
  dropout: 0.02
  speckle: 0.002
  rate_hz: 25.0
fixtures:
- name: table
  shape: box
  pose:
    xyz: [0.45, 0.0, -0.025]
    rpy: [0.0, 0.0, 0.0]
  size: [1.2, 1.4, 0.05]
targets:
  position_min: [0.3, -0.45, 0.1]
  position_max: [0.75, 0.45, 0.55]
  rpy_min: [2.6416, -0.5, -3.1416]
  rpy_max: [3.6416, 0.5, 3.1416]
  min_clearance_m: 0.1
tool:
  default:
    size: [0.08, 0.12, 0.15]
    offset: [0.0, 0.0, 0.075]
  size_min: [0.04, 0.04, 0.02]
  size_max: [0.14, 0.22, 0.22]
  offset_min: [-0.02, -0.02, 0.0]
  offset_max: [0.02, 0.02, 0.04]
obstacles:
  count_min: 0
  count_max: 3
  shapes: [box, cylinder]
  footprint_min: 0.05
  footprint_max: 0.25
  height_min: 0.1
  height_max: 0.6
  speed_min: 0.0
  speed_max: 0.5
  moving_fraction: 0.5
  toward_path_fraction: 0.5
limits: {ee_speed: 0.5, joint_speed_fraction: 0.8}
control: {rate_hz: 50.0, critic_threshold: 0.8, mode: protective, episode_s: 10.0, max_cloud_age_s: 0.1}
