<?xml version="1.0"?>
<opencv_storage>
<!-- The emulator's 960 x 1080 side-by-side (2:1 pixels) camera seen through a wide-angle laparoscope lens: barrel distortion (k1 -0.30) and a small misalignment of the eyes (HIL tests of rectification; written with OpenCV's FileStorage; T in mm). -->
<image_width>960</image_width>
<image_height>1080</image_height>
<M1 type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    685.5 0. 481. 0. 1371. 537.5 0. 0. 1.</data></M1>
<D1 type_id="opencv-matrix">
  <rows>1</rows>
  <cols>5</cols>
  <dt>d</dt>
  <data>
    -0.29999999999999999 0.089999999999999997 0.00059999999999999995
    -0.00040000000000000002 0.</data></D1>
<M2 type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    686.87099999999998 0. 478.60000000000002 0. 1373.742
    542.29999999999995 0. 0. 1.</data></M2>
<D2 type_id="opencv-matrix">
  <rows>1</rows>
  <cols>5</cols>
  <dt>d</dt>
  <data>
    -0.28000000000000003 0.080000000000000002 -0.00050000000000000001
    0.00029999999999999997 0.</data></D2>
<R type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    0.99999350002654164 0.0020089836299567272 0.002993975524559996
    -0.0019909837034566401 0.99998000008166654 -0.0060029509878700652
    -0.0030059754755600546 0.0059969510123700359 0.99997750009187492</data></R>
<T type_id="opencv-matrix">
  <rows>3</rows>
  <cols>1</cols>
  <dt>d</dt>
  <data>
    -4. 0.029999999999999999 0.02</data></T>
</opencv_storage>
