"""The camera in numpy: intrinsics and their changes under resize/crop/flip (``intrinsics``), where a
camera comes from (``sources``: explicit values, a field of view, OpenCV/COLMAP calibration files, EXIF,
a scene's ``cam.txt`` read by ``cam_txt``) and lens undistortion (``undistort``). Torch's projection and
warping are mgdepth.geometry."""
