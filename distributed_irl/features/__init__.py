"""Feature extraction (pure numpy): the 80-entry binary risk features of Konar et al. in `risk`."""
