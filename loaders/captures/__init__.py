"""Capture files and dataset layouts → `Scan`, one module per format (the registry finds them by name):

* `loaders.captures.sens`        ScanNet `.sens` (version 4), read in place
* `loaders.captures.record3d`    Record3D `.r3d` (a zip with LZFSE depth and confidence)
* `loaders.captures.arkitscenes` ARKitScenes raw video folders (`lowres_wide`, `lowres_depth`, `.traj`)
* `loaders.captures.scannetpp`   ScanNet++ iPhone folders (`rgb.mkv`, `depth.bin`, JSON or COLMAP poses)
* `loaders.captures.nerfstudio`  nerfstudio `transforms.json` with depth

`loaders.captures.common` holds what they share: camera conventions, the delivered frame size, content
sniffing and the `input` description `inspect` prints.
"""
