"""fcopt: optimal control-voltage profiles for the PTB Flow Comparator piston prover."""

__version__ = "0.1.0"
