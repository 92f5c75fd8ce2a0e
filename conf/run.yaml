# dogbo-run: one BO setting (or a sweep with -m) on simulated hardware.
#   dogbo-run method=se perturbation=0.6 runs=10 trials=15
#   dogbo-run -m controller=5d method=se,dog,adjusted_dog perturbation=0,0.2,0.4,0.6
defaults:
  - controller: 5d
  - method: adjusted_dog
  - simulator: hardware        # the level the feature (or, for ite, behaviour) map comes from
  - _self_

perturbation: 0.0              # hardware robots' parameters scaled in [1-p, 1+p], one draw per run
runs: 50
trials: 50
ninit: 2                       # random initial trials
seed: 0
refit_gate: true               # feature/prior methods refit once costs span > 50 (reference)
warm_start: false              # fits start from the previous trial's hyperparameters (faster)
features: dog                  # dog (scalar) | dog4 (4-vector)
hardware_episode_s: 30.0
nthread: 2                     # MuJoCo threads of the hardware simulation
torch_threads: 1               # torch threads of the GP fits and acquisition
map:
  source: shipped              # shipped (assets/maps) | cache (build with dogbo-map if missing)
  grid_size: ${controller.grid_size}
  episode_s: 5.0
  cache_dir: ${oc.env:DOGBO_CACHE,${oc.env:HOME}/.cache/dogbo}/maps
elites:                        # the behaviour map of method=ite (dogbo-elites)
  source: shipped              # shipped (assets/maps/elites_*) | cache (build with dogbo-elites if missing)
  evaluations: 20000           # the spec of a cache build (see conf/elites.yaml; default descriptors)
  init: 2000
  batch_size: 500
  episode_s: 5.0
  cache_dir: ${oc.env:DOGBO_CACHE,${oc.env:HOME}/.cache/dogbo}/elites
results_dir: results           # one Parquet per setting, named by its content hash

hydra:
  run:
    dir: outputs/run/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
