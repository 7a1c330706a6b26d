"""Component laws of the Flow Comparator, written once as CasADi expressions.

Every function here takes CasADi SX/MX symbols or floats and returns an expression of the
same kind. Components know nothing about optimisation or simulation: the plant assembles them,
and the simulator, the optimiser and the fitter all use that one assembly.
"""
