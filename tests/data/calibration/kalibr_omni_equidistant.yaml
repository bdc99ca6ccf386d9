cam0:
  camera_model: omni
  intrinsics: [0.8, 300.0, 300.0, 376.0, 240.0]
  distortion_model: equidistant
  distortion_coeffs: [0.01, 0.002, -0.001, 0.0003]
  rostopic: /cam0/image_raw
  resolution: [752, 480]
