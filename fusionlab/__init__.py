"""fusionlab: which camera+LiDAR fusion step keeps a BEV 3D detector working on corrupted data."""

__version__ = "0.1.0"
