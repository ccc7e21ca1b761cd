"""The Object-to-Manipulation Graph: relations and adjacency (:mod:`.omg`), a pure-torch GCN
(:mod:`.gcn`) and a plotting CLI (``python -m affnav_sb3.graph.show``)."""

from affnav_sb3.graph.gcn import GCN, GCN_PRESETS, GraphConvolution
from affnav_sb3.graph.omg import OMGraph, hashed_word_vectors
from affnav_sb3.planning.problem import MANIPULATIONS

__all__ = [
    "GCN",
    "GCN_PRESETS",
    "MANIPULATIONS",
    "GraphConvolution",
    "OMGraph",
    "hashed_word_vectors",
]
