"""Search3D: hierarchical open-vocabulary 3D segmentation (Takmaz et al., RA-L 2025).

The core never imports rerun; recorders/ does.
"""

__version__ = "0.1.0"
