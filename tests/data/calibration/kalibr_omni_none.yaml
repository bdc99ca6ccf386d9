cam0:
  camera_model: omni
  intrinsics: [1.0, 161.0, 161.0, 300.0, 270.0]
  distortion_model: none
  distortion_coeffs: []
  rostopic: /camera/image_raw
  resolution: [640, 480]
