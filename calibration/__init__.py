"""Calibration of everything rehabvr measures with: depth intrinsics, camera
extrinsics, the cable robot's frame and the headset's yaw, plus the
``calibration.toml`` file that carries them.  Pure numpy/scipy/OpenCV.
"""
