"""Object features (paper step 4): top-K views by visible pixels, multi-level crops, mean crop embedding."""
