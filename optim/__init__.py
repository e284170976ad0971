"""diffcell.optim: batched design optimisers (GA, NSGA-II, gradient multistart, baselines).

Installed from the repository's ``optim/`` folder as ``diffcell.optim``. Optimisers know only
a batched cost and its bounds; they never import environments or training code.
"""
