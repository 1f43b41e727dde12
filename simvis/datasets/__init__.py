"""Visibility labels for real driving datasets.

* KITTI object detection, one module per job: ``simvis.datasets.kitti_calibration`` reads and writes ``calib``
  and converts the camera-frame boxes into the velodyne frame (sensor at the origin);
  ``simvis.datasets.kitti_labels`` reads and writes ``label_2`` (types, difficulty); ``simvis.datasets.kitti_frames``
  is the folder layout (frame ids, their files); ``simvis.datasets.kitti_visibility`` labels each object with
  ``simvis.visibility`` beside KITTI's own ``truncated`` and ``occluded``. (KITTI's AP metric is
  ``simvis.detect.kitti``, the detector's.)
* ``simvis.datasets.nuscenes`` -- nuScenes, read from its JSON tables (no devkit needed): visibility from
  LIDAR_TOP for every sample annotation beside nuScenes' camera-based visibility token.
* ``simvis.datasets.table`` -- the per-object rows: columns, CSV / Parquet files, the summary table.

``scripts/label_dataset.py`` is the command-line front-end. See docs/lidar.md ("Visibility labels for KITTI
and nuScenes").
"""
