"""diffcell.training: SB3 and Brax PPO drivers, evaluation and reports.

Installed from the repository's ``training/`` folder as ``diffcell.training``; the only part
of diffcell that imports torch.
"""
