"""Scan folders on disk → `Scan`, one module per layout (the registry finds them by name):

* `loaders.scan_folder.scannet`    ScanNet SensReader export and the OpenMask3D processed layout
* `loaders.scan_folder.threerscan` 3RScan `sequence/` folders
* `loaders.scan_folder.redwood`    Redwood / Open3D RGB-D folders with `.log` trajectories
* `loaders.scan_folder.tum`        TUM RGB-D sequences

`loaders.scan_folder.common` holds what the layouts share.
"""
