"""Clips on disk and in memory: the gfm clip format, KITTI odometry and image folders."""
