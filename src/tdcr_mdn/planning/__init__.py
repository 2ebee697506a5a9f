"""Planning under kinematic uncertainty (the paper's Sec. 5, Figs. 6-7): environments, the
bound on the probability of collision of a GMM (Eq. 8-10, after Patil et al.), its Monte Carlo
check, a PRM in tendon space for the nominal trajectory, and Bayesian optimisation of it."""
