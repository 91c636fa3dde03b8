"""Dataset readers (no torch): BOP-format scenes with semantic 3D keypoints."""

from semkp_rs.datasets.bop import BopDataset, BopInstance

__all__ = ["BopDataset", "BopInstance"]
