"""Minimum-lap-time optimal control (CasADi direct collocation, Ipopt)."""
