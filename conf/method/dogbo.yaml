# dogbo's recommended method: adjusted DoG with the mismatch GP on phi_sim and a zero prior mean,
# chosen on runs 1-50 by dogbo.results.claims.select_recommended (docs/results/recommend/selection.md)
name: dogbo
options:
  episode_ratio: 0.16666666666666666  # 5 s map / 30 s hardware episodes
  scale: 10.0                         # s of d = (phi_sim - c phi_hw) / s
  learn_scale: false
  mismatch_mean: zero                 # prior mean 0: far from the trials, g_bar -> 0 and phi_adj -> [phi_sim, 0]
  mismatch_space: phi                 # g on phi_sim, not on the 50-D x
