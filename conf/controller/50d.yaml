# virtual neuromuscular controller, 50 multipliers (SPEC §3.2)
name: 50d
grid_size: 200000  # Sobol points of the feature map (SPEC §6)
