"""Rerun recordings (`.rrd`) as input (loader "rrd"): `index` walks the chunks once with Rerun's own
reader, `reader` chooses the camera and timeline and reads frames (see its docstring)."""
