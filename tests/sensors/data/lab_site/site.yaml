# A lab site whose cameras are image folders (made by tests/sensors/data/make_lab_site.py: the simulator's
# renders of scenario 1, so nothing here is a real recording). Paths are relative to this file's folder.
name: image-folder test site
kind: lab
arena: {xmin: -1.5, xmax: 1.5, ymin: -1.5, ymax: 1.5, ceiling: 2.5}
geofence: {margin_m: 0.2, ceiling_margin_m: 0.3}
obstacles:
  - {shape: cylinder, x: 0.4659, y: -0.4236, yaw: 0.0000, size: [0.1697, 0.1697, 0.5403]}
  - {shape: box, x: -0.6346, y: 0.5255, yaw: 0.4323, size: [0.3708, 0.3789, 0.3478]}
  - {shape: box, x: 0.6657, y: 0.7561, yaw: 0.1533, size: [0.3895, 0.3655, 0.3236]}
  - {shape: box, x: 1.1061, y: 0.1107, yaw: 1.7901, size: [0.8209, 0.4221, 1.0241]}
  - {shape: box, x: -0.3723, y: -0.1197, yaw: 1.0965, size: [0.8000, 0.3000, 1.1000]}
  - {shape: cylinder, x: -1.0435, y: -0.7046, yaw: 0.0000, size: [0.4070, 0.4070, 0.6606]}
top_camera:
  source: top
  calibration: top_view.yaml
  width: 128
  height: 128
fpv:
  kind: folder
  rgb: fpv/rgb
  depth: fpv/depth
  depth_scale_m: 0.001
  intrinsics: {width: 128, height: 85, fx: 67.4419, fy: 76.6720, cx: 63.5000, cy: 42.0000}
  mount: {offset_m: [0.06, 0.0, 0.0], pitch_down_deg: 25.0}
mocap:
  kind: natnet
  server: 127.0.0.1
  multicast: null
  drone_body: drone0
  tracked_objects:
    fire_extinguisher_0: fire_extinguisher
    blue_box_0: blue_box
    black_box_0: black_box
    drawer_0: drawer
  stale_timeout_s: 0.5
drone:
  id: drone0
  endpoint: tcp/127.0.0.1:7447
