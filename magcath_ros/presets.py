"""Named settings for a catheter that swings, in a leaf module without imports: ``magcath bringup``,
a process launcher, passes them to the nodes it starts without loading the controller itself.

SI units.
"""

#: The feedback's settings for a catheter that swings (docs/closed_loop.md, "A catheter that swings"), on
#: top of its defaults (the quasi-static loop): corrections shaped at the destination's modes, the images
#: compared with the model's moving tip, settled once the model's swing is within 0.3 mm, the catheter
#: refitted at each settled target, and "not settling" only after 30 frames (6 s at 5 Hz: a move's swing
#: of 10 mm takes ln(10 / 0.3) / (zeta omega) = 5.7 s to fall to 0.3 mm at the first mode's 1.3 Hz and
#: damping ratio of 0.075). ``bench/closed_loop_dynamic.py`` measures them ("after, ZVD");
#: ``magcath demo --closed-loop`` and ``magcath bringup --sim`` run the feedback node with them.
SWINGING_CATHETER = {"shaping": "zvd", "shape_moves": False, "observe_motion": True, "settle_swing": 3e-4,
                     "calibrate_online": True, "settle_timeout_frames": 30}  # fmt: skip

#: The simulated catheter's segments on the dynamic simulator of ``magcath demo --closed-loop`` and
#: ``magcath bringup --sim``: few enough for its dynamics to keep up with real time on the demo's one
#: executor (:mod:`magcath_ros.closed_loop_demo` says why), and beside the other nodes' processes.
DYNAMIC_SEGMENTS = 40
