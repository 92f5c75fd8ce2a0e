# @package _global_
# Choosing dogbo's recommended method, stage 1: the candidate variants of the adjusted kernel,
# fixed before any of them was run, on the selection draw (runs 1-50) of the two cheap cells of
# its goals (5-D and 9-D at ±60 %). `python scripts/recommend.py` applies the rule of
# dogbo.results.claims.select_recommended to these tables beside the figures' dog and se; the
# chosen one is the `dogbo` method, which runs every cell of the figures (the 50-D ones of the
# goals included) and the confirmation draw (+experiment=confirm).
#
#   dogbo-run -m +experiment=recommend results_dir=docs/results/recommend
defaults:
  - override /hydra/sweeper: grids

runs: 50
seed: 0

hydra:
  sweep:
    dir: figures/recommend
    subdir: ${hydra.job.num}_${controller.name}_${simulator.level}_p${perturbation}
  sweeper:
    grids:
      # the candidates: the mismatch GP on phi_sim (A), with the scale s learned (B), with a
      # zero prior mean (C)
      - &cells {method: adjusted_dog, method.options.mismatch_space: phi, method.options.learn_scale: "false,true",
                controller: 5d, map.source: shipped, perturbation: 0.6, trials: 20}
      - {<<: *cells, method.options.learn_scale: false, method.options.mismatch_mean: zero}
      - {<<: *cells, controller: 9d, map.source: cache}
      - {<<: *cells, controller: 9d, map.source: cache, method.options.learn_scale: false,
         method.options.mismatch_mean: zero}
