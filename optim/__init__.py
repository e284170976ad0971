"""diffcell.optim: batched design optimisers (GA, NSGA-II, gradient multistart, baselines).

Population methods are ask/tell strategies (:class:`GA`, :class:`NSGA2`) over explicit state,
run to their end by :func:`run` as one compiled program, or driven from the host.

Installed from the repository's ``optim/`` folder as ``diffcell.optim``. Optimisers know only
a batched cost and its bounds; they never import environments or training code.
"""

from .baselines import global_search, multistart_sqp, sqp
from .evosax_strategies import Evosax, EvosaxState, evosax_minimize
from .ga import (AdaptFeasibleMutation, BlendCrossover, GAOutput, GASettings, GaussianMutation,
                 HeuristicCrossover, IntermediateCrossover, PolynomialMutation,
                 ScatteredCrossover, SimulatedBinaryCrossover, StochasticUniformSelection,
                 TournamentSelection, TwoStageGA, TwoStageState, ga, ga_run, two_stage_ga,
                 two_stage_ga_run)
from .gradient import GradientMultistart, GradientSettings, GradientState, multistart
from .hybrid import hybrid_polish
from .minimize import METHODS, minimize
from .nsga2 import NSGA2Settings, nsga2, nsga2_run
from .problem import Problem
from .result import Result
from .strategy import GA, NSGA2, Evaluation, GAState, NSGA2State, evaluate, run

__all__ = [
    "Problem",
    "Result",
    "GA",
    "NSGA2",
    "GAState",
    "NSGA2State",
    "Evaluation",
    "evaluate",
    "run",
    "minimize",
    "METHODS",
    "ga",
    "ga_run",
    "GASettings",
    "GAOutput",
    "StochasticUniformSelection",
    "TournamentSelection",
    "IntermediateCrossover",
    "ScatteredCrossover",
    "HeuristicCrossover",
    "BlendCrossover",
    "AdaptFeasibleMutation",
    "GaussianMutation",
    "SimulatedBinaryCrossover",
    "PolynomialMutation",
    "two_stage_ga",
    "TwoStageGA",
    "TwoStageState",
    "two_stage_ga_run",
    "nsga2",
    "nsga2_run",
    "NSGA2Settings",
    "multistart",
    "GradientSettings",
    "GradientMultistart",
    "GradientState",
    "sqp",
    "hybrid_polish",
    "multistart_sqp",
    "global_search",
    "evosax_minimize",
    "Evosax",
    "EvosaxState",
]
