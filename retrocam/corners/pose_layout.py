"""What the pose kernel (pose_kernels.py) takes and returns, without importing numba.

``retrocam/pose_solutions.py`` builds the kernel's ``params`` and reads its flags
with these; with the kernels built ahead of time (aot.py) numba is never imported.
"""

#: Bits of the returned flags, per solution ``s`` shifted by ``2 s``.
POSE_OK = 1
COV_OK = 2
#: A corner, or IPPE's translation, is NaN or infinite (no solution is then filled in).
NONFINITE = 16
#: The corners' undistortion did not invert the lens (nothing was solved): the caller
#: undistorts them by OpenCV and passes them in.
UNDISTORT_FAILED = 32

#: Indices into ``params`` of ``solve_detection``: a ``CornerNoiseModel``'s fields as
#: numbers, then whether the image clips next to the corners (1) or not (0).
P_EDGE_SAMPLES = 0  # 0: the patch's width
P_EDGE_PX_ERROR = 1
P_RANDOM_FLOOR = 2
P_PRIOR_DOF = 3
P_COMMON_PER_BLUR = 4
P_COMMON_FLOOR = 5
P_MIN_NOISE = 6
P_MIN_BLUR = 7
P_COMMON_PER_RANDOM = 8
P_CLIPPED_PX = 9
P_CLIPPED = 10
N_PARAMS = 11
