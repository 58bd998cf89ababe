"""Inputs → `Scan`: readers found through the registry (`loaders.registry`), pose estimation
(`loaders.kiss_icp`), and writers in `loaders.export`."""

from loaders.registry import LoaderSpec, find_loader, loaders, open_scan, register, supported_inputs

__all__ = ["LoaderSpec", "find_loader", "loaders", "open_scan", "register", "supported_inputs"]
