"""Visibility labels for real driving datasets.

* ``simvis.datasets.kitti`` -- KITTI object detection: read ``label_2`` and ``calib``, convert the camera-frame
  boxes into the velodyne frame (sensor at the origin) and label each object with ``simvis.visibility``
  beside KITTI's own ``truncated`` and ``occluded``.
* ``simvis.datasets.nuscenes`` -- nuScenes, read from its JSON tables (no devkit needed): visibility from
  LIDAR_TOP for every sample annotation beside nuScenes' camera-based visibility token.
* ``simvis.datasets.table`` -- the per-object rows: columns, CSV / Parquet files, the summary table.

``scripts/label_dataset.py`` is the command-line front-end. See docs/lidar.md ("Visibility labels for KITTI
and nuScenes").
"""
