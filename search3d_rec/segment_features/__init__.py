"""Segment features and semantic merging (paper step 5): 2D segments, pixel-aligned crop features fused
per 3D segment, then neighbouring segments with similar features merged."""
