# dogbo-elites: MAP-Elites behaviour map of a controller on a fidelity level (IT&E, SPEC §6).
#   dogbo-elites controller=5d simulator=no_boom
#   dogbo-elites -m simulator=simple_gears,no_boom export=assets/maps   (also write shipped maps)
#   dogbo-elites evaluations=2000 init=500 descriptor.bins.speed=5        (a quick, coarse map)
# A killed build resumes: run the same command again; it continues at the generation it was in.
defaults:
  - elites_schema         # the types (dogbo/apps/_schema.py): a bad value fails at once
  - controller: 5d        # conf/controller/*.yaml
  - simulator: hardware   # conf/simulator/*.yaml: the level MAP-Elites simulates
  - _self_

evaluations: 20000        # simulation budget: 5 s episodes (that of the 20,000-point 5-D feature map)
init: 2000                # uniform random controllers before variation starts
batch_size: 500           # offspring per generation (one batched simulation)
episode_s: 5.0
seed: 0
iso_sigma: 0.01           # iso+line variation (Vassiliades & Mouret 2018) on the unit cube
line_sigma: 0.2
descriptor:               # dogbo.behaviour: ranges in physical units, bins per dimension
  ranges:
    step_period: [0.15, 0.55]   # s
    speed: [0.40, 1.10]         # m/s
    torso_pitch: [0.00, 0.20]   # rad
  bins:
    step_period: 10
    speed: 10
    torso_pitch: 10
nthread: 2
cache_dir: ${oc.env:DOGBO_CACHE,${oc.env:HOME}/.cache/dogbo}/elites
export: null              # directory to export the finished map into, e.g. assets/maps
progress: true

hydra:
  help:
    app_name: dogbo-elites
    header: |
      dogbo-elites: build a MAP-Elites behaviour map for the IT&E baseline (method=ite).

      MAP-Elites (pyribs) over a gait descriptor (step period, speed, torso pitch) of the
      controller on simulator=: evaluations 5 s episodes in batched generations of
      batch_size, the first init of them uniform. A killed build resumes at its generation;
      a finished map is found in cache_dir by its content key; export= also writes it as
      a shipped map. Writes elites.json and elites.png into the run directory.

      Examples:
        dogbo-elites controller=5d simulator=no_boom
        dogbo-elites evaluations=2000 init=500 descriptor.bins.speed=5
        dogbo-elites -m simulator=simple_gears,no_boom export=assets/maps

    footer: |
      Use --hydra-help for Hydra's own options (launchers, sweepers, output directories).
  run:
    dir: outputs/elites/${controller.name}_${simulator.level}/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/elites/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${controller.name}_${simulator.level}
  job:
    chdir: false
