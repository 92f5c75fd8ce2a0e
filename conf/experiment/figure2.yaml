# @package _global_
# Figure 2 of the paper: parameter errors (SPEC §6-7). Hardware robots perturbed by ±20/40/60 %
# (5-D, 9-D; 20 trials) and ±20/40/50 % (50-D VNMC; 30 trials), 50 runs each, on the hardware
# level's feature maps; `dogbo` is dogbo's recommended method; `dog` on unperturbed hardware is
# the "no mismatch" line of each panel.
#
#   dogbo-run -m +experiment=figure2                              one setting after another
#   dogbo-run -m +experiment=figure2 hydra/launcher=joblib hydra.launcher.n_jobs=2 nthread=1
#   dogbo-run -m +experiment=figure2 hydra/launcher=submitit_slurm hydra.launcher.partition=...
#   dogbo-report figures/figure2/results --out figures/figure2
#
# Resumable: run the same command again (same hydra.sweep.dir) and every finished setting is
# reused, a killed one resumes from its trial journal. A command-line override applies to every
# cell (`method=se runs=5`). map.source=cache takes the shipped map of the same key (5-D, 9-D and
# 50-D hardware), else the cache's, else builds it into the cache (dogbo-map).
defaults:
  - override /hydra/sweeper: grids

runs: 50
seed: 0                          # runs are seeded 1..50 (the reference's); confirmation: first_run_seed=101

hydra:
  sweep:
    dir: figures/figure2
    subdir: ${hydra.job.num}_${controller.name}_${method.name}_p${perturbation}
  sweeper:
    grids:
      - controller: 5d
        map.source: shipped
        perturbation: 0.2,0.4,0.6
        method: se,dog,adjusted_dog,dogbo,random
        trials: 20
      - controller: 9d
        map.source: cache
        perturbation: 0.2,0.4,0.6
        method: se,dog,adjusted_dog,dogbo,random
        trials: 20
      - controller: 50d
        map.source: cache
        perturbation: 0.2,0.4,0.5
        method: se,dog,adjusted_dog,dogbo,random
        trials: 30
      # no mismatch: DoG on the robot its map was simulated on
      - {controller: 5d, map.source: shipped, perturbation: 0.0, method: dog, trials: 20}
      - {controller: 9d, map.source: cache, perturbation: 0.0, method: dog, trials: 20}
      - {controller: 50d, map.source: cache, perturbation: 0.0, method: dog, trials: 30}
