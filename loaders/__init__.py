"""Inputs → `Scan`. Importing this package registers every loader module."""

from importlib import import_module

from loaders.registry import LoaderSpec, find_loader, loaders, open_scan, register, supported_inputs

# Each module registers itself; a module that is not written yet is simply absent.
for _module in ("synthetic", "scan_folder", "mcap", "colmap", "kiss_icp"):
    try:
        import_module(f"loaders.{_module}")
    except ModuleNotFoundError as _err:
        if _err.name != f"loaders.{_module}":
            raise

__all__ = ["LoaderSpec", "find_loader", "loaders", "open_scan", "register", "supported_inputs"]
