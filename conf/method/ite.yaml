# Intelligent Trial and Error (Cully et al. 2015): M-BOA over a MAP-Elites behaviour map
# (dogbo-elites); its grid is the map's elites; no random initial trials, nothing fitted
name: ite
options:
  kappa: 0.05          # UCB mu + kappa sigma
  lengthscale: 0.4     # Matern-5/2 in the [0, 1]-scaled descriptor space
  noise: 0.001         # noise variance
  variance: 1.0        # signal variance
  stop_rule: false     # Cully's stop once best seen >= stop_ratio x best predicted (off: fixed budget)
  stop_ratio: 0.9
