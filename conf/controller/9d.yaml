# reactive stepping controller, all 9 parameters
name: 9d
grid_size: 100000  # Sobol points of the feature map (SPEC §6)
