"""Precomputed simulation over a controller's grid ("big simulation"): feature maps
(``features``: DoG, cost and status on a Sobol grid) and MAP-Elites behaviour maps (``elites``),
sharing one store (``store``: content keys, atomic files, shipped assets). Knows nothing of GPs.
"""
