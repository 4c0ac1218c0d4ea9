"""The paper's analysis experiments (Cetin et al. 2022, section 3 and appendix B).

* :mod:`sb3_alix.analysis.dataset` -- the random-policy offline data (pixels and states), cached.
* :mod:`sb3_alix.analysis.agents` -- the Table 2 agents, SARSA policy evaluation, policy improvement.
* :mod:`sb3_alix.analysis.measurements` -- the fixed-batch curves (Figures 2, 3, 7; Jacobian norm).
* :mod:`sb3_alix.analysis.offline` -- the offline experiment and its command
  ``python -m sb3_alix.analysis.offline``.
* :mod:`sb3_alix.analysis.report` -- Table 2 beside the paper's numbers, the plots, raw curves.
"""
