"""Vision-language encoders behind one interface (see base.py)."""
