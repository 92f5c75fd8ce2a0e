# dogbo-run: one BO setting (or a sweep with -m) on simulated hardware.
#   dogbo-run method=se perturbation=0.6 runs=10 trials=15
#   dogbo-run -m controller=5d method=se,dog,adjusted_dog perturbation=0,0.2,0.4,0.6 hydra.sweep.dir=sweeps/5d
#   dogbo-report sweeps/5d                 (the sweep's tables are in sweeps/5d/results)
# Run the same sweep again (same hydra.sweep.dir): finished settings are reused, a killed one resumes.
defaults:
  - run_schema                 # the types (dogbo/apps/_schema.py): runs=abc fails at once
  - controller: 5d
  - method: adjusted_dog
  - simulator: hardware        # the level the feature (or, for ite, behaviour) map comes from
  - _self_

perturbation: 0.0              # hardware robots' parameters scaled in [1-p, 1+p], one draw per run
runs: 50
trials: 50
ninit: 2                       # random initial trials
seed: 0                        # runs are seeded 1000·seed + 1, + 2, ... (seed 0: the reference's 1..50)
first_run_seed: null           # or seed the runs first_run_seed, + 1, ... (101: a fresh draw 101..150)
refit_gate: true               # feature/prior methods refit once costs span > 50 (reference)
warm_start: false              # fits start from the previous trial's hyperparameters (faster)
features: dog                  # dog (scalar) | dog4 (4-vector)
hardware_episode_s: 30.0
nthread: 2                     # MuJoCo threads of the hardware simulation
torch_threads: 1               # torch threads of the GP fits and acquisition
map:
  source: shipped              # shipped (assets/maps) | cache (shipped if its key matches, else the cache,
                               # built with dogbo-map if missing)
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
results_dir: null              # one Parquet per setting, named by its content hash; null: <sweep dir>/results
                               # with -m (the settings of a sweep share it), <run dir>/results without

hydra:
  help:
    app_name: dogbo-run
    header: |
      dogbo-run: Bayesian optimisation of a robot controller on simulated hardware.

      One BO setting: `runs` runs of `trials` trials each, advancing in lockstep. The
      method (method=) models the walking cost with a GP whose kernel is shaped by the
      simulated feature map of controller= on simulator=; each run tries its picks on its
      own `hardware` robot, perturbed by ±perturbation. With -m, a Hydra sweep of settings.

      Each setting writes one Parquet table into results_dir (default: results/ inside the
      run directory, or inside the sweep directory for -m, shared by the sweep's settings).
      Asked again in the same place, a finished setting is reused and a killed one resumes
      from its journal. dogbo-report DIR draws the tables under DIR.

      Examples:
        dogbo-run method=se perturbation=0.6 runs=10 trials=15
        dogbo-run -m method=se,dog,adjusted_dog perturbation=0.6 runs=10 trials=15 hydra.sweep.dir=sweeps/p06
        dogbo-report sweeps/p06

    footer: |
      Use --hydra-help for Hydra's own options (launchers, sweepers, output directories).
  run:
    dir: outputs/run/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
