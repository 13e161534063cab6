%YAML 1.2
---
# The emulator's 640 x 480 test camera seen through a wide-angle laparoscope lens: barrel distortion (k1 -0.30) and a small misalignment of the eyes (HIL tests of rectification; written with OpenCV's FileStorage; T in mm).
image_width: 640
image_height: 480
M1: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 457., 0., 321.39999999999998, 0., 457., 238.09999999999999,
       0., 0., 1. ]
D1: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.29999999999999999, 0.089999999999999997,
       0.00059999999999999995, -0.00040000000000000002, 0. ]
M2: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 457.91399999999999, 0., 318.19999999999999, 0.,
       457.91399999999999, 241.59999999999999, 0., 0., 1. ]
D2: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.28000000000000003, 0.080000000000000002,
       -0.00050000000000000001, 0.00029999999999999997, 0. ]
R: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 0.99999350002654164, 0.0020089836299567272,
       0.002993975524559996, -0.0019909837034566401, 0.99998000008166654,
       -0.0060029509878700652, -0.0030059754755600546,
       0.0059969510123700359, 0.99997750009187492 ]
T: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ -4., 0.029999999999999999, 0.02 ]
