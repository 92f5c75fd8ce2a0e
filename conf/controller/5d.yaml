# reactive stepping controller, 5 free parameters (SPEC §3.1)
name: 5d
grid_size: 20000  # Sobol points of the feature map (SPEC §6)
