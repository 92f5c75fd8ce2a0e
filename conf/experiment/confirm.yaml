# @package _global_
# The confirmation draw of dogbo's recommended method: fresh robots (runs seeded 101-150), in the
# settings of its goals (dogbo.results.claims.GOALS), beside DoG, SE and the reference protocol's
# adjusted DoG on the same robots. Never used to choose or tune anything: docs/paper.md reports it
# beside the selection draw (runs 1-50, the figures' own runs).
#
#   dogbo-run -m +experiment=confirm results_dir=docs/results/confirm
#
# Resumable as figure2; the maps are the figures' (built into the cache on first use).
defaults:
  - override /hydra/sweeper: grids

runs: 50
seed: 0
first_run_seed: 101

hydra:
  sweep:
    dir: figures/confirm
    subdir: ${hydra.job.num}_${controller.name}_${simulator.level}_${method.name}_p${perturbation}
  sweeper:
    grids:
      - {controller: 5d, map.source: shipped, perturbation: 0.6, trials: 20, method: "dogbo,dog,se,adjusted_dog"}
      - {controller: 9d, map.source: cache, perturbation: 0.6, trials: 20, method: "dogbo,dog,se,adjusted_dog"}
      - {controller: 50d, map.source: cache, perturbation: 0.5, trials: 30, method: "dogbo,dog,se,adjusted_dog"}
      - {controller: 50d, map.source: cache, simulator: "simple_gears,no_boom", perturbation: 0.0, trials: 50,
         method: "dogbo,se,adjusted_dog"}
