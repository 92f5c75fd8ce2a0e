# the 1-D variant: phi_sim - s * g_bar
name: adjusted_dog_1d
options:
  episode_ratio: 0.16666666666666666  # 5 s map / 30 s hardware episodes
  scale: 10.0                         # s of d = (phi_sim - c phi_hw) / s (the reference's hand-set value)
  learn_scale: false
  mismatch_mean: constant             # constant (reference: fitted constant mean) | zero (prior mean 0)
  mismatch_space: x                   # x (reference: g on the controller parameters) | phi (g on phi_sim)
