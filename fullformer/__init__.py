"""FullFormer: generating 3D shapes with interiors."""
__version__ = "0.1.0"
