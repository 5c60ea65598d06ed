"""`companion bench robustness`: a seeded Monte Carlo sweep over an airframe family.

``family`` draws a case and builds its scenario, ``judge`` gives a run's verdict (crash,
divergence, sustained oscillation; hold and circle RMSE), ``sweep`` runs cases on local
processes or Ray and summarises them.
"""
