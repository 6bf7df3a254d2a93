# The paper's set-up as a site file (docs/site.md): a ceiling webcam over a 3 x 3 m arena, an Intel RealSense
# D435i on the drone streaming colour + aligned depth from the Orange Pi 5B, OptiTrack Motive streaming NatNet,
# the onboard node reached over mutual TLS. Every address, id and measurement below is an EXAMPLE: survey your
# own arena, calibrate your own cameras (docs/site.md, "Calibration") and put your own addresses in.
# Relative paths are relative to this file's folder.
name: paper lab (example)
kind: lab

arena: {xmin: -1.5, xmax: 1.5, ymin: -1.5, ymax: 1.5, ceiling: 2.5}   # world ENU, origin on the floor, m
geofence: {margin_m: 0.2, ceiling_margin_m: 0.3}

# surveyed obstacles the NMPC and the goal checks avoid (no names: targets are found in pixels)
obstacles:
  - {shape: box, x: -0.37, y: -0.12, yaw: 1.10, size: [0.80, 0.30, 1.10]}
  - {shape: cylinder, x: -1.04, y: -0.70, size: [0.41, 0.41, 0.66]}

top_camera:
  source: 0                       # /dev/video0; or rtsp://192.168.1.30/stream, or a folder of images
  calibration: ../calibration/top_view.yaml   # written by `agentic-diffusion calibrate top-view`
  width: 1280
  height: 720
  timeout_s: 2.0

fpv:
  kind: zenoh                     # colour + aligned depth from the onboard RealSense publisher, over the link
  intrinsics: {width: 640, height: 480, fx: 604.0, fy: 604.0, cx: 319.5, cy: 239.5}   # `rs-enumerate-devices -c`
  mount: {offset_m: [0.06, 0.0, 0.0], pitch_down_deg: 25.0}                        # on the body: FLU, m / deg

mocap:
  kind: natnet                    # OptiTrack Motive; VICON through a zenoh bridge: kind: zenoh
  server: 192.168.1.10            # the Motive PC
  local: 192.168.1.20             # this machine on the mocap network
  command_port: 1510
  data_port: 1511
  multicast: 239.255.42.99        # null for unicast
  drone_body: drone0              # rigid-body names as Motive's asset list spells them
  tracked_objects:
    blue_box: blue_box
    extinguisher: fire_extinguisher
    black_box: black_box
    drawer: drawer
  stale_timeout_s: 0.5

drone:
  id: drone0
  endpoint: tls/192.168.1.20:7447   # where `agentic-diffusion onboard --listen ... --certs ...` listens
  certs: ../keys                    # `agentic-diffusion keys init --out keys --drone-id drone0`: the ground side
