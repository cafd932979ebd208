"""UCY data pipeline: .vsp parsing, densification, homography, cleaning, cached scenes, imported recordings."""
