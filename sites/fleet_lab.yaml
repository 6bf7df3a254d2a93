# A fleet in one arena as a site file (docs/site.md, "A fleet"): the paper's arena, one ceiling webcam and one
# OptiTrack Motive shared by two drones, each with its own onboard computer (Orange Pi + RealSense D435i), its own
# rigid body and its own FPV stream, all of them reached through the fleet's zenoh router. Every address, id and
# measurement below is an EXAMPLE: survey your own arena, calibrate your own cameras and put your own addresses in.
# Relative paths are relative to this file's folder.
name: fleet lab (example)
kind: lab

arena: {xmin: -1.5, xmax: 1.5, ymin: -1.5, ymax: 1.5, ceiling: 2.5}   # world ENU, origin on the floor, m
geofence: {margin_m: 0.2, ceiling_margin_m: 0.3}

obstacles:
  - {shape: box, x: -0.37, y: -0.12, yaw: 1.10, size: [0.80, 0.30, 1.10]}
  - {shape: cylinder, x: -1.04, y: -0.70, size: [0.41, 0.41, 0.66]}

top_camera:                       # one camera over the whole arena, shared by every drone
  source: 0
  calibration: ../calibration/top_view.yaml
  width: 1280
  height: 720

fpv:                              # every drone's camera unless its entry gives its own `fpv:`; a zenoh stream
  kind: zenoh                     # comes on the drone's own keys (ad/v2/<id>/fpv) over its own link
  intrinsics: {width: 640, height: 480, fx: 604.0, fy: 604.0, cx: 319.5, cy: 239.5}
  mount: {offset_m: [0.06, 0.0, 0.0], pitch_down_deg: 25.0}

mocap:                            # one motion-capture system: no drone_body here, each drone names its own
  kind: natnet
  server: 192.168.1.10
  local: 192.168.1.20
  multicast: 239.255.42.99
  tracked_objects:
    blue_box: blue_box
    extinguisher: fire_extinguisher
  stale_timeout_s: 0.5

# `agentic-diffusion keys init --out keys --drone-id drone0 --drone-id drone1` (also writes the router's certificate)
# `agentic-diffusion router --listen tls/0.0.0.0:7447 --certs keys --drones drone0,drone1` on 192.168.1.2
# `agentic-diffusion onboard --router tls/192.168.1.2:7447 --drone-id drone0 --fleet drone1 --certs keys ...` on
# each drone (--fleet: the others, which its NMPC keeps clear of)
router: tls/192.168.1.2:7447      # the ground joins it as a zenoh client; leave it out to reach each drone's endpoint

drones:
  - id: drone0
    mocap_body: drone0            # rigid-body names as Motive's asset list spells them
    certs: ../keys
  - id: drone1
    mocap_body: drone1
    certs: ../keys
    fpv:                          # this one's camera sits differently
      kind: zenoh
      intrinsics: {width: 640, height: 480, fx: 604.0, fy: 604.0, cx: 319.5, cy: 239.5}
      mount: {offset_m: [0.08, 0.0, -0.02], pitch_down_deg: 30.0}
