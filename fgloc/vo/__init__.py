"""VO building blocks: front ends (keypoints, matching, LK) and the robust rigid planar fit."""
