"""SB3 features extractors. ``OMGExtractor`` is the paper's Object-to-Manipulation Graph."""

from affnav_sb3.extractors.omg import ABLATIONS, OMGExtractor, omg_policy_kwargs

__all__ = ["ABLATIONS", "OMGExtractor", "omg_policy_kwargs"]
