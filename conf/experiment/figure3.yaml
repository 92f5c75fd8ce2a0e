# @package _global_
# Figure 3 of the paper: under-modelling (SPEC §6-7). The 50-D VNMC on unperturbed hardware as
# the real robot, with its feature map (and, for IT&E, its behaviour map) simulated on a cheaper
# level: simple_gears (small mismatch) or no_boom (large); 50 runs x 50 trials.
#
#   dogbo-run -m +experiment=figure3
#   dogbo-run -m +experiment=figure3 hydra/launcher=joblib hydra.launcher.n_jobs=2 nthread=1
#   dogbo-run -m +experiment=figure3 hydra/launcher=submitit_slurm hydra.launcher.partition=...
#   dogbo-report figures/figure3/results --out figures/figure3
#
# Resumable as figure2. The maps are the shipped ones (assets/maps) when their keys match, else built
# into the cache on first use: the 200,000-point feature map and a behaviour map of the same
# simulation budget (elites.evaluations) per level.
defaults:
  - override /controller: 50d
  - override /hydra/sweeper: grids

runs: 50
trials: 50
seed: 0
perturbation: 0.0
map:
  source: cache
elites:
  source: cache
  evaluations: ${controller.grid_size}   # the feature map's budget of 5 s episodes

hydra:
  sweep:
    dir: figures/figure3
    subdir: ${hydra.job.num}_${simulator.level}_${method.name}
  sweeper:
    grids:
      - simulator: simple_gears,no_boom
        method: adjusted_dog,dogbo,ite,cost_prior,se,random
