%YAML:1.0
---
calibration_time: "Fri Dec 18 06:20:00 2026"
nFrames: 12
flags: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 2.3051e+02, 1.5e-01, 3.1822e+02, 0., 2.3197e+02,
       2.4405e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 4
   dt: d
   data: [ -1.2e-01, 2.0e-02, -6.0e-04, 5.0e-04 ]
xi: 8.0e-01
used_imgs:
   - "shot00.png"
   - "shot01.png"
extrinsic_parameters: !!opencv-matrix
   rows: 2
   cols: 6
   dt: d
   data: [ 0.1, 0.2, 0.3, 0.01, 0.02, 0.3, 0.1, 0.2, 0.3, 0.01, 0.02,
       0.3 ]
rms: 9.35e-02
