"""Closed-loop studies without processes: unicycle kinematics, the servo controller, and measurements
computed from the true pose (exactly, or through the camera and the epipolar estimator)."""
