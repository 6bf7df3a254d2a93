%YAML 1.2
---
image_width: 128
image_height: 128
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 192., 0., 63.5, 0., 192., 63.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
rms_reprojection_error_px: 0.
R_wc: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1., 0., 0., 0., -1., 0., 0., 0., -1. ]
t_wc: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ 0., 0., 3. ]
homography_pixel_to_floor: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 0.015625, 0., -0.99218749999999989, 0., -0.015625,
       0.99218749999999989, 0., 0., 1. ]
top_view_rms_px: 0.
marker_ids: !!opencv-matrix
   rows: 1
   cols: 0
   dt: d
   data: []
