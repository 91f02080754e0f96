"""Worker ergonomics: 18-joint 3D pose, plane-projected joint angles, REBA and RULA scores and reports."""

from sitepose.ergonomics.reba import RebaBoth, RebaInputs, RebaResult, reba_arrays, score_reba, score_reba_both
from sitepose.ergonomics.rula import RulaBoth, RulaInputs, RulaResult, rula_arrays, score_rula, score_rula_both

__all__ = ["RebaBoth", "RebaInputs", "RebaResult", "RulaBoth", "RulaInputs", "RulaResult", "reba_arrays",
           "rula_arrays", "score_reba", "score_reba_both", "score_rula", "score_rula_both"]
