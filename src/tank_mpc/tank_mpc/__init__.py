"""MPC of the tank line (pure CasADi: Radau collocation NLP and structured QP) and the MPC node."""
