"""nnwarp: fast nonlinear deformable bodies by neural-network warping of linear FEM.

Reference: R. Luo, T. Shao, H. Wang, W. Xu, X. Chen, K. Zhou, Y. Yang, "NNWarp: Neural
Network-based Nonlinear Deformation", IEEE TVCG 26(4):1745-1759, 2020.
"""

from nnwarp.mesh.tetmesh import TetMesh

__all__ = ["TetMesh"]
__version__ = "0.1.0"
