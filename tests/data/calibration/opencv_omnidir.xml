<?xml version="1.0"?>
<opencv_storage>
<calibration_time>"Fri Dec 18 06:20:00 2026"</calibration_time>
<image_width>800</image_width>
<image_height>600</image_height>
<flags>2</flags>
<camera_matrix type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    1.9012e+02 0. 4.0150e+02 0. 1.8975e+02 2.9830e+02 0. 0. 1.</data></camera_matrix>
<distortion_coefficients type_id="opencv-matrix">
  <rows>1</rows>
  <cols>4</cols>
  <dt>d</dt>
  <data>
    -4.0e-02 4.0e-03 4.0e-04 -3.0e-04</data></distortion_coefficients>
<xi type_id="opencv-matrix">
  <rows>1</rows>
  <cols>1</cols>
  <dt>d</dt>
  <data>
    1.0036e+00</data></xi>
<rms>1.25e-01</rms>
</opencv_storage>
