"""Clips on disk and in memory: the gfm clip format, KITTI odometry, image folders and videos
(the public API is :mod:`adaptation.data.clips`)."""
