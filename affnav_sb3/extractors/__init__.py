"""SB3 features extractors: ``OMGExtractor`` (the paper's Object-to-Manipulation Graph, and its
ablations) and the paper's baselines ``ObjNavExtractor`` (OBJNAVIGATION) and ``IntExpExtractor``
(INTEXP). They import only graph and perception, so any SB3 project can use them."""

from affnav_sb3.extractors.intexp import IntExpExtractor, intexp_policy_kwargs
from affnav_sb3.extractors.objnav import ObjNavExtractor, objnav_policy_kwargs
from affnav_sb3.extractors.omg import ABLATIONS, OMGExtractor, omg_policy_kwargs

__all__ = [
    "ABLATIONS",
    "IntExpExtractor",
    "OMGExtractor",
    "ObjNavExtractor",
    "intexp_policy_kwargs",
    "objnav_policy_kwargs",
    "omg_policy_kwargs",
]
