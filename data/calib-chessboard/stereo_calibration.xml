<?xml version="1.0"?>
<opencv_storage>
<image_width>640</image_width>
<image_height>480</image_height>
<M1 type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    528.58686549918218 0. 341.94104196052257 0. 528.58686549918218
    233.17962159820564 0. 0. 1.</data></M1>
<D1 type_id="opencv-matrix">
  <rows>1</rows>
  <cols>5</cols>
  <dt>d</dt>
  <data>
    -0.2744823481625428 0.063017127074535426 0. 0. 0.</data></D1>
<M2 type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    528.58686549918218 0. 326.68548134529135 0. 528.58686549918218
    249.9997147894662 0. 0. 1.</data></M2>
<D2 type_id="opencv-matrix">
  <rows>1</rows>
  <cols>5</cols>
  <dt>d</dt>
  <data>
    -0.26773646364357045 0.068324901317398601 0. 0. 0.</data></D2>
<R type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    0.99998420448833603 0.0038201116628577988 0.0041228049569572763
    -0.0037759394629742009 0.99993595280083303 -0.010669235092654925
    -0.0041632985722582713 0.01065349910469246 0.99993458281120806</data></R>
<T type_id="opencv-matrix">
  <rows>3</rows>
  <cols>1</cols>
  <dt>d</dt>
  <data>
    -3.3255411705262774 0.037772581608000413 -0.061746282415912714</data></T>
</opencv_storage>
