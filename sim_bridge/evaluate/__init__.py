"""Offline evaluation of the fusion core (paper §IV, Table I): ``cp-eval``.

One SUMO run per seed (libsumo, lock-step, no bus) gives per-frame ground truth and vehicle
tables; virtual sensor views are computed once per noise level from those tables; then the
*same* ``cp_fusion_server.core.FusionCore`` as the live server fuses each configuration, and
``metrics`` scores every frame against ground truth over the area of interest.
"""
