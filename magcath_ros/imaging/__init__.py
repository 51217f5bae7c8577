"""MR images of the catheter, no ROS: the slice geometry (:mod:`.slices`), the image model
(:mod:`.render`) and the tracker's core (:mod:`.tracker`). SI units, base frame."""
