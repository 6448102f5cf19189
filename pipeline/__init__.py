"""panoplan: sparse 360-degree panoramas of a home in, 2D floorplan out (SALVe, ECCV 2022)."""

__version__ = "0.1.0"
