"""The real data sets of the evaluation: the KITTI object samples (:mod:`.kitti_files` on disk,
:mod:`.kitti_truth` their labels, :mod:`.lidar_rings` rings for scans without them, :mod:`.kitti`
the LiDAR-only depth, :mod:`.kitti_cv` leave-one-frame-out), the litter frame and the chessboard
seen by a VLP-16 (:mod:`.litter`, :mod:`.chessboard`) and the RGB-D frames (:mod:`.rgbd`).
"""
