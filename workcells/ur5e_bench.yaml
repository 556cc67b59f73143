# A second cell with a UR5e (published DH kinematics) and a front camera:
# proves that nothing in Toolaware is Indy7-specific.
name: UR5e bench cell
robot:
  model: ur5e
  base:
    xyz: [0.0, 0.0, 0.0]
    rpy: [0, 0, 0]
  home: []
  ee_frame: ''
  limit_overrides: []
workspace:
  pose:
    xyz: [0.45, 0.0, 0.3]
    rpy: [0.0, 0.0, 0.0]
  size: [0.64, 0.8, 0.6]
  resolution: 0.04
cameras:
- name: front
  pose:
    xyz: [1.35, 0.6, 0.9]
    rpy: [-2.1119, -0.0, 2.1588]
  fov_deg: [87.0, 58.0]
  intrinsics: null
  resolution: [424, 240]
  range_m: [0.3, 3.0]
  noise_base_m: 0.001
  noise_quadratic: 0.002
  dropout: 0.02
  speckle: 0.002
  rate_hz: 30.0
fixtures:
- name: table
  shape: box
  pose:
    xyz: [0.4, 0.0, -0.025]
    rpy: [0.0, 0.0, 0.0]
  size: [1.0, 1.2, 0.05]
- name: pedestal
  shape: cylinder
  pose:
    xyz: [0.0, 0.0, -0.0]
    rpy: [0.0, 0.0, 0.0]
  size: [0.15, 0.15, 0.02]
targets:
  position_min: [0.25, -0.35, 0.1]
  position_max: [0.65, 0.35, 0.5]
  rpy_min: [2.7416, -0.4, -3.1416]
  rpy_max: [3.5416, 0.4, 3.1416]
  min_clearance_m: 0.1
tool:
  default:
    size: [0.06, 0.06, 0.1]
    offset: [0.0, 0.0, 0.05]
  size_min: [0.04, 0.04, 0.02]
  size_max: [0.14, 0.22, 0.22]
  offset_min: [-0.02, -0.02, 0.0]
  offset_max: [0.02, 0.02, 0.04]
obstacles:
  count_min: 0
  count_max: 2
  shapes: [box, cylinder]
  footprint_min: 0.05
  footprint_max: 0.25
  height_min: 0.1
  height_max: 0.5
  speed_min: 0.0
  speed_max: 0.5
  moving_fraction: 0.5
  toward_path_fraction: 0.5
limits: {ee_speed: 0.5, joint_speed_fraction: 0.8}
control: {rate_hz: 50.0, critic_threshold: 0.8, mode: protective, episode_s: 10.0, max_cloud_age_s: 0.1}
