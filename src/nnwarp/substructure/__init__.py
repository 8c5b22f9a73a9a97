"""Substructuring: domains, their graph and hierarchy, and the hierarchical NNWarp simulator
(Luo et al. 2020, Sec. 4; Barbic and Zhao 2011)."""
